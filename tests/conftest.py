import os
import tempfile

import pytest
from hypothesis import HealthCheck, settings

# Servers started by the tests keep their state (missions) in a scratch directory, never the user's.
os.environ.setdefault("PLIANT_STATE_DIR", tempfile.mkdtemp(prefix="pliant-test-state-"))

settings.register_profile(
    "default", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("ci", max_examples=300, deadline=None, derandomize=True)
settings.register_profile("thorough", max_examples=5000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default"))


@pytest.fixture
def sitl_rig():
    """The SITL (simulator + MAVLink autopilot on a free UDP port + emulated servos), in process."""
    from pliant.control.params import default_params
    from pliant.hardware.sitl.rig import SitlConfig, SitlRig

    r = SitlRig(default_params(), SitlConfig(mavlink_bind=("127.0.0.1", 0))).start()
    yield r
    r.stop()
