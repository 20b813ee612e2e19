import pytest
from fastapi.testclient import TestClient

from pliant.server.settings import Settings
from pliant.web.app import create_app

TOKEN = "test-token-123"


@pytest.fixture
def settings():
    return Settings(port=0, token=TOKEN, ui=False, sim_surface_x_m=0.5, record_dir="", state_dir="")


@pytest.fixture
def client(settings):
    app = create_app(settings, TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        yield c


@pytest.fixture
def ui_client():
    app = create_app(
        Settings(port=0, token=TOKEN, ui=True, sim_surface_x_m=0.5, record_dir="", state_dir=""), TOKEN
    )
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        yield c


def core_of(client):
    """The in-process flight core behind a TestClient's app (tests may look inside it)."""
    return client.app.state.core


ROBOT_KEYS = ("phase", "armed", "p_DE_ref", "p_WB_target", "pitch_ref_deg", "yaw_ref_deg", "compensate",
              "arm_torque_enabled", "killed")  # fmt: skip


def robot(state):
    """What a command can change: the targets, the phase and the modes (not the measured state)."""
    d = {k: state[k] for k in ROBOT_KEYS}
    d["holder"] = state["control"]["holder"]
    d["safety"] = state["safety"]["state"]
    return d
