"""A stiffness change on the simulator, closed-loop through the API: the end effector stays where it
is (the body moves, by the kinematic coupling), and the snapshot says what changed the arm's
reference (a command and its path, a protection such as a retract)."""

import math

from tests.integration.conftest import core_of
from tests.integration.test_api import fly, wait_for


def _settled(client, pred=lambda s: True, timeout=30.0):
    """The state once the body and the arm have stopped moving (and ``pred`` holds)."""

    def still(s):
        return (
            pred(s)
            and s["ee_W"] is not None
            and math.hypot(*s["v_WB"]) < 0.005
            and math.dist(s["p_WB"], s["p_WB_target"]) < 0.005
        )

    wait_for(client, still, timeout)
    return wait_for(client, still, timeout)  # twice: still at two moments, not passing through


def test_stiffness_change_in_flight_keeps_the_end_effector_and_moves_the_body(client):
    fly(client)
    s0 = _settled(client)
    for k in (290.0, 100.0):
        r = client.post("/api/arm/stiffness", json={"k_N_per_m": k})
        assert r.status_code == 200, r.text
        a = r.json()["applied"]
        dz_mm = abs(a["height_mm"] - s0["p_DE_ref"][2] * 1e3)
        assert dz_mm > 20  # the arm's height changes a lot between these two stiffnesses
        assert a["ee_moved_mm"] == 0.0 and abs(a["body_moved_mm"] - dz_mm) < 0.1
        s1 = _settled(client, lambda s, a=a: abs(s["p_DE_meas"][2] * 1e3 - a["height_mm"]) < 3.0)
        moved_ee = math.dist(s1["sim"]["ee_W_true"], s0["sim"]["ee_W_true"])
        moved_body = math.dist(s1["p_WB_target"], s0["p_WB_target"])
        print(f"{k:.0f} N/m: arm {dz_mm:.1f} mm, body {moved_body * 1e3:.1f} mm, ee {moved_ee * 1e3:.1f} mm")
        assert moved_ee < 0.005, moved_ee  # (it moved 57 mm when the body stayed)
        assert abs(moved_body * 1e3 - dz_mm) < 0.1  # the body's target, by the arm's change
        assert abs(math.dist(s1["p_WB"], s0["p_WB"]) * 1e3 - dz_mm) < 10.0  # and the body went there
        ch = s1["arm_ref_change"]
        assert ch["by"] == "command" and ch["origin"] == "http" and "stiffness" in ch["text"]
        s0 = s1


def test_stiffness_change_on_the_ground_moves_the_end_effector_and_says_how_far(client):
    s0 = client.get("/api/state").json()
    assert s0["landed"]
    r = client.post("/api/arm/stiffness", json={"k_N_per_m": 290.0})
    assert r.status_code == 200, r.text
    a, warnings = r.json()["applied"], r.json()["warnings"]
    dz_mm = abs(a["height_mm"] - s0["p_DE_ref"][2] * 1e3)
    assert abs(a["ee_moved_mm"] - dz_mm) < 1e-6 and a["body_moved_mm"] == 0.0
    assert any(f"moves {a['ee_moved_mm']:.0f} mm" in w and "not flying" in w for w in warnings), warnings


def test_arm_ref_change_names_a_protection_that_reset_the_arm(client):
    """A servo fault's retract centres the arm: the snapshot's cause is the protection, not the
    command before it."""
    fly(client)
    assert client.post("/api/arm/stiffness", json={"k_N_per_m": 280}).status_code == 200
    wait_for(client, lambda s: s["p_DE_meas"] and s["p_DE_meas"][2] > 0.19, 30)
    assert client.get("/api/state").json()["arm_ref_change"]["by"] == "command"
    core_of(client).sim.inject_servo_fault(1, "overheating")
    s = wait_for(client, lambda s: s["safety"]["state"] == "arm_retract", 30)
    ch = wait_for(client, lambda s: s["arm_ref_change"]["by"] == "safety", 30)["arm_ref_change"]
    assert "arm_retract" in ch["text"] and "overheating" in ch["text"] and ch["origin"] == ""
    assert ch["seq"] > 0
    del s
