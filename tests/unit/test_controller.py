"""The controller's latched kill (server/controller.py): no tick can undo it."""

import threading

import pytest

from pliant.control.params import default_params
from pliant.hardware.sim import SimArm, SimConfig, SimFlight, Simulator
from pliant.server import messages as m
from pliant.server.commands import CommandError, CommandProcessor
from pliant.server.controller import Controller, Phase, Targets
from pliant.server.sessions import Sessions
from pliant.server.settings import Settings


class RecordingFlight(SimFlight):
    def __init__(self, sim):
        super().__init__(sim)
        self.sent = []
        self.killed = False

    def send_actuators(self, cmd):
        self.sent.append(("after kill" if self.killed else "before kill", cmd))
        super().send_actuators(cmd)

    def kill(self):
        self.killed = True
        super().kill()


class BlockingArm(SimArm):
    """Blocks the tick between reading the flight state and sending commands, on demand."""

    def __init__(self, sim):
        super().__init__(sim)
        self.block = False
        self.entered = threading.Event()
        self.release = threading.Event()

    def read_state(self):
        if self.block:
            self.entered.set()
            assert self.release.wait(10)
        return super().read_state()


def _flying():
    P = default_params()
    sim = Simulator(P, SimConfig(seed=1, start_hovering=True))
    flight, arm = RecordingFlight(sim), BlockingArm(sim)
    ctl = Controller(P, flight, arm, Targets(p_WB=(0.0, 0.0, -1.0)), phase=Phase.FLYING)
    for _ in range(5):
        ctl.tick(0.004)
        sim.run(0.004)
    assert flight.sent and sim.armed
    return P, sim, flight, arm, ctl


def test_controller_kill_during_a_tick_stays_killed_and_nothing_is_sent_after_it():
    P, sim, flight, arm, ctl = _flying()
    arm.block = True
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("r", ctl.tick(0.004)))
    t.start()
    assert arm.entered.wait(10)  # the tick is running: it has read the flight state
    ctl.kill("test")
    arm.release.set()
    t.join(10)
    assert result["r"].phase == Phase.KILLED
    assert ctl.phase == Phase.KILLED
    assert not [s for s in flight.sent if s[0] == "after kill"]
    assert not sim.armed
    # later ticks cannot undo it either, whatever the phase they computed
    arm.block = False
    for _ in range(10):
        assert ctl.tick(0.004).phase == Phase.KILLED
    ctl.phase = Phase.IDLE  # a stray write does not clear the latch
    assert ctl.phase == Phase.KILLED
    sessions = Sessions(0.5)
    sid = sessions.open("script", "script")
    proc = CommandProcessor(ctl, P, Settings(), sessions)
    with pytest.raises(CommandError) as e:
        proc.apply(m.ArmMotors(id=1, deadline=1e9, session=sid))
    assert e.value.status == 409 and "killed" in str(e.value)
    assert e.value.refusal.kind == "protection" and e.value.refusal.name == "killed"


def test_controller_kill_reset_only_on_the_ground_disarmed():
    P, sim, flight, arm, ctl = _flying()
    sessions = Sessions(0.5)
    sid = sessions.open("script", "script")
    proc = CommandProcessor(ctl, P, Settings(), sessions)
    ctl.kill("test")
    with pytest.raises(CommandError, match="on the ground"):
        proc.apply(m.ResetKill(id=1, deadline=1e9, session=sid))  # still in the air, falling
    for _ in range(3000):  # fall to the ground (3 s)
        sim.step()
    assert sim.landed
    proc.apply(m.ResetKill(id=2, deadline=1e9, session=sid))
    assert ctl.phase == Phase.IDLE
    d = proc.apply(m.ArmMotors(id=3, deadline=1e9, session=sid))  # arming is allowed again (a device call)
    d.call()
    d.then(None)
    assert sim.armed and ctl.phase == Phase.IDLE
