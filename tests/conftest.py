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


# --- the order and the split of `make test` (two workers, pytest-xdist --dist loadfile) -----------
# Only wall time depends on these; no test depends on another module having run before it.

#: The modules that take minutes (measured with ``--durations=0``), longest first: they start first, so
#: that on two workers the short ones fill in around them. Every other module keeps its place after them.
LONG_FIRST = (
    "tests/browser/",
    "tests/integration/test_examples.py",
    "tests/integration/test_flight_core.py",
)


def _rank(nodeid: str) -> int:
    return next((i for i, p in enumerate(LONG_FIRST) if nodeid.startswith(p)), len(LONG_FIRST))


def pytest_collection_modifyitems(config, items):  # noqa: ARG001
    items.sort(key=lambda item: _rank(item.nodeid))  # stable: each module's tests stay in file order


#: One unit of work, run one after the other on one worker: the browser tests (one chromium at a time:
#: its software WebGL takes a core; two at once took longer than one after the other). The examples
#: used to be in it too (missions whose regulation runs in the web front, kept away from chromium), but
#: with the field console's browser tests the unit alone took the whole run (about 15 min of 15 on a
#: quiet machine): the examples now start first on the other worker.
ONE_UNIT = ("tests/browser/",)


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """Whole modules per worker, in the order above, with the modules of ``ONE_UNIT`` as one unit."""
    if config.getoption("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class Scheduling(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return "one-unit" if nodeid.startswith(ONE_UNIT) else super()._split_scope(nodeid)

    config.option.loadscopereorder = False  # keep the order above (xdist sorts by test count otherwise)
    return Scheduling(config, log)
