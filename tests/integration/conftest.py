import pytest
from fastapi.testclient import TestClient

from pliant.server.app import create_app
from pliant.server.settings import Settings

TOKEN = "test-token-123"


@pytest.fixture
def settings():
    return Settings(port=0, token=TOKEN, ui=False, sim_surface_x_m=0.5, record_dir="")


@pytest.fixture
def client(settings):
    app = create_app(settings, TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        yield c


@pytest.fixture
def ui_client():
    app = create_app(Settings(port=0, token=TOKEN, ui=True, sim_surface_x_m=0.5, record_dir=""), TOKEN)
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {TOKEN}"
        yield c
