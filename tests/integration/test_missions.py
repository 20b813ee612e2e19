"""Missions through the API on the simulator, and the Python client."""

import pytest

from pliant.web.client import Client, PliantAPIError


@pytest.fixture
def api(client):
    return Client("http://testserver", "test-token-123", http=client)


def push_mission(abort_on="critical", ramp_s=8.0):
    return {
        "name": "push",
        "abort_on": abort_on,
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 240, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.15, "contact_N": 0.3, "max_distance_m": 1.0},
            # raise the stiffness and keep pressing with the base: the load must reach the critical level
            {
                "type": "push",
                "stiffness_to_N_per_m": 290,
                "ramp_s": ramp_s,
                "base_speed_m_s": 0.02,
                "duration_s": ramp_s + 10,
            },
            {"type": "retract"},
            {"type": "land", "timeout_s": 20},
        ],
    }


def test_mission_push_aborts_on_the_folding_warning_before_the_fold(api):
    m = api.start_mission(push_mission())
    assert m["state"] in ("pending", "running")
    with pytest.raises(PliantAPIError) as exc:  # one mission at a time
        api.start_mission(push_mission())
    assert exc.value.status == 409
    done = api.wait_mission(m["id"], timeout_s=90)
    assert done["state"] == "aborted", (done["message"], done["log"])
    assert "folding critical" in done["message"] or "fold_retract" in done["message"]
    assert "retracted" in done["log"]
    s = api.state()
    assert s["sim"]["folded"] == "", done  # the monitor acted before the arm folded
    assert s["folding"]["level"] != "critical"


def test_mission_abort_by_the_operator(api):
    m = api.start_mission(
        {"steps": [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 30}]}
    )
    api.wait_for(lambda s: s["phase"] == "flying", timeout_s=20)
    api.abort_mission(m["id"])
    done = api.wait_mission(m["id"], timeout_s=10)
    assert done["state"] == "aborted" and "operator" in done["message"]
    assert api.mission(m["id"])["id"] == m["id"]
    with pytest.raises(PliantAPIError) as exc:
        api.mission("m999")
    assert exc.value.status == 404


def test_mission_step_failure_is_reported(api):
    m = api.start_mission({"steps": [{"type": "land"}]})  # cannot land on the ground
    done = api.wait_mission(m["id"], timeout_s=10)
    assert done["state"] == "failed" and "cannot land" in done["message"]


def test_client_async_variant(client):
    import asyncio

    import httpx

    from pliant.web.app import create_app  # noqa: F401 - the app is already running in `client`
    from pliant.web.client import AsyncClient

    async def go():
        transport = httpx.ASGITransport(app=client.app)
        async with AsyncClient("http://testserver", "test-token-123") as ac:
            ac._http = httpx.AsyncClient(
                transport=transport,
                base_url="http://testserver",
                headers={"Authorization": "Bearer test-token-123"},
            )
            s = await ac.state()
            r = await ac.set_stiffness(150)
            return s, r

    s, r = asyncio.run(go())
    assert s["phase"] == "idle" and r["ok"]
