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


def _drain(sim, remaining):
    """The pack drained to ``remaining`` (as a long flight would): the energy the simulator counts."""
    sim.energy_Wh = (1.0 - remaining) * sim.usable_energy_Wh()


def test_failsafe_a_critical_battery_lands_and_refuses_the_next_take_off(client):
    fly(client)
    sim = core_of(client).sim
    _drain(sim, 0.15)  # below the critical 20 %
    s = wait_for(client, lambda s: s["safety"]["state"] == "battery_landing", timeout=30)
    assert "battery critical" in s["safety"]["reason"] and "%" in s["safety"]["reason"]
    assert s["phase"] == "landing"
    s = wait_for(client, lambda s: s["landed"] and s["phase"] == "idle", timeout=60)
    assert s["safety"]["state"] == "nominal" and s["alerts"]["battery"] == "critical"
    client.post("/api/vehicle/disarm")  # (the landing may have disarmed it already)
    r = client.post("/api/vehicle/arm")
    assert r.status_code == 409 and "battery critical" in r.text and "charge or replace" in r.text, r.text
    assert not sim.armed
    _drain(sim, 0.9)  # a fresh pack
    wait_for(client, lambda s: s["alerts"]["battery"] == "ok", timeout=30)
    assert client.post("/api/vehicle/arm").status_code == 200
    _drain(sim, 0.15)  # armed on the ground, and the pack reads critical before take-off
    wait_for(client, lambda s: s["alerts"]["battery"] == "critical", timeout=30)
    r = client.post("/api/vehicle/takeoff", json={"altitude_m": 1.0})
    assert r.status_code == 409 and "battery critical" in r.text, r.text
    _drain(sim, 0.9)
    wait_for(client, lambda s: s["alerts"]["battery"] == "ok", timeout=30)
    r = client.post("/api/vehicle/takeoff", json={"altitude_m": 1.0})
    assert r.status_code == 200, r.text
    wait_for(client, lambda s: s["phase"] == "flying", timeout=60)  # flies again


def test_failsafe_battery_warn_only_keeps_flying(settings):
    from fastapi.testclient import TestClient

    from pliant.web.app import create_app
    from tests.integration.conftest import TOKEN

    app = create_app(settings.model_copy(update={"battery_failsafe": "warn"}), TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        fly(c)
        _drain(core_of(c).sim, 0.15)
        s = wait_for(c, lambda s: s["alerts"]["battery"] == "critical", timeout=30)
        # the alert, and no landing: a few more snapshots in flight, nominal
        seq = s["seq"]
        s = wait_for(c, lambda s: s["seq"] > seq + 50, timeout=30)
        assert s["phase"] == "flying" and s["safety"]["state"] == "nominal"
