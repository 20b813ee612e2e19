"""Failsafes closed-loop on the simulator, through the running server."""

from tests.integration.conftest import core_of
from tests.integration.test_api import fly, wait_for
from tests.polling import loop_stuck


def test_failsafe_link_loss_holds_then_lands(client):
    fly(client)
    sim_flight = core_of(client).controller.flight
    sim_flight.inject_link_loss(True)
    s = wait_for(client, lambda s: s["safety"]["state"] == "link_hold", timeout=30)
    assert s["link"] == "lost"
    s = wait_for(client, lambda s: s["safety"]["state"] == "link_landing", timeout=30)
    sim_flight.inject_link_loss(False)
    s = wait_for(client, lambda s: s["landed"], timeout=60)
    assert any("link_hold -> link_landing" in w for w in s["warnings"])


def test_failsafe_servo_fault_retracts_or_turns_torque_off(client):
    fly(client)
    sim = core_of(client).sim
    client.post("/api/arm/stiffness", json={"k_N_per_m": 280})
    wait_for(client, lambda s: s["p_DE_meas"] and s["p_DE_meas"][2] > 0.19)
    sim.inject_servo_fault(1, "overheating")
    s = wait_for(client, lambda s: s["safety"]["state"] == "arm_retract", timeout=30)
    assert "overheating" in s["safety"]["reason"]
    s = wait_for(client, lambda s: abs(s["p_DE_meas"][2] - 0.137) < 0.005, timeout=30)  # home, torque-limited
    assert sim.servo_speed_fraction < 1.0
    sim.inject_servo_fault(1, "missing")
    s = wait_for(client, lambda s: s["safety"]["state"] == "arm_torque_off", timeout=30)
    assert not sim.torque_enabled


def test_failsafe_kill_works_even_when_the_loop_is_stuck(client):
    fly(client)
    core = core_of(client)
    with loop_stuck(core.controller) as release:  # the loop thread blocks inside its next tick
        r = client.post("/api/vehicle/kill", json={"confirm": True})
        assert r.status_code == 200
        assert not release.is_set()  # answered while the loop is still stuck
        assert not core.sim.armed
    # the latch is the phase at once (and the sim disarmed, asserted above); the snapshot's safety state
    # and `armed` flag follow at the next tick (a snapshot between can show phase killed, safety
    # nominal, armed true): wait for all three
    killed = lambda s: s["phase"] == "killed" and s["safety"]["state"] == "killed" and s["armed"] is False  # noqa: E731
    wait_for(client, killed, timeout=30)


def test_after_a_servo_fault_the_operator_turns_torque_back_on(client):
    fly(client)
    sim = core_of(client).sim
    sim.inject_servo_fault(0, "overheating")
    wait_for(client, lambda s: s["safety"]["state"] == "arm_retract", timeout=30)
    assert sim.servo_speed_fraction < 1.0
    sim.inject_servo_fault(0, "")
    s = wait_for(client, lambda s: s["safety"]["state"] == "nominal", timeout=30)
    assert sim.servo_speed_fraction == 1.0  # the retract's torque limit ended with it
    sim.inject_servo_fault(2, "overload")
    s = wait_for(client, lambda s: s["safety"]["state"] == "arm_torque_off", timeout=30)
    assert not s["arm_torque_enabled"]
    r = client.post("/api/arm/torque", json={"enabled": True})
    assert r.status_code == 409 and "overload" in r.json()["detail"]
    assert not sim.torque_enabled
    sim.inject_servo_fault(2, "")
    s = wait_for(client, lambda s: s["safety"]["state"] == "nominal", timeout=30)
    assert not s["arm_torque_enabled"]  # healthy again, but torque stays off until the operator says
    assert client.post("/api/arm/torque", json={"enabled": True}).status_code == 200
    s = wait_for(client, lambda s: s["arm_torque_enabled"], timeout=30)
    assert sim.torque_enabled
    for bad in ({"enabled": "yes"}, {}, {"enabled": True, "x": 1}):
        assert client.post("/api/arm/torque", json=bad).status_code == 422
