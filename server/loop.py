"""The flight core's fixed-rate control loop: the only owner of the clock.

One thread runs at ``control_rate_hz`` (:class:`~pliant.server.ticker.Ticker`). Each tick:

1. applies what the :class:`~pliant.server.inbox.Inbox` holds (latest targets, queued commands; past
   their deadline: never), through the :class:`~pliant.server.commands.CommandProcessor`, and
   finishes device calls the worker completed;
2. advances the simulator to the wall clock (when it is a backend);
3. lets the :class:`~pliant.server.supervisor.Supervisor` evaluate the failsafes;
4. runs one :class:`~pliant.server.controller.Controller` tick (pose control, allocation, coupling,
   IK, folding monitor, then validated commands to the backends);
5. builds the snapshot (:func:`~pliant.server.snapshot.build_snapshot`) and hands it on: to the
   front's sender and, at the record rate, to the recorder (both only queue it: nothing is encoded
   or written on this thread);
6. answers the commands it applied, stamped with the time the tick sent its commands.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import msgspec

from pliant.control.params import Params
from pliant.hardware.sim import AnySimulator
from pliant.server import authority
from pliant.server import messages as m
from pliant.server.alerts import AlertLog
from pliant.server.commands import CommandError, CommandProcessor, Deferred, outcome_of, refused
from pliant.server.controller import Controller, Phase, TickResult
from pliant.server.inbox import Inbox, expired
from pliant.server.journal import Journal
from pliant.server.recorder import describe_free
from pliant.server.sessions import Sessions
from pliant.server.snapshot import Parts, build_snapshot
from pliant.server.supervisor import Supervisor
from pliant.server.ticker import Ticker
from pliant.server.worker import DeviceWorker

log = logging.getLogger("pliant.loop")

FLYING = (Phase.FLYING, Phase.TAKEOFF, Phase.LANDING)
#: a state snapshot's encoded size before one has been recorded (measured: about 3 kB in flight)
STATE_BYTES_GUESS = 3000

#: the vehicle commands the core logs with who sent them (arm, take-off, land, the kill reset)
_VEHICLE: dict[type, str] = {
    m.ArmMotors: "arm",
    m.DisarmMotors: "disarm",
    m.Takeoff: "take-off",
    m.Land: "land",
    m.ResetKill: "kill reset",
}
#: commands about sessions and alerts, never logged (their effects are their own alerts)
_UNLOGGED = (
    m.TeleopBeat,
    m.AckAlert,
    m.OpenSession,
    m.CloseSession,
    m.ResolveKey,
    m.Resume,
    m.ReleaseControl,
    m.TakeControl,
    m.ResetLoopStats,
)


@dataclass
class LoopOutputs:
    """Where the loop's products go. Each must return at once (queue, never encode or send)."""

    publish: Callable[[m.Snapshot], None]
    answer: Callable[[m.Command, m.Outcome], None]
    operator_link: Callable[[float], m.LinkView]
    mission: Callable[[], m.MissionView | None] = lambda: None


class ControlLoop:
    def __init__(
        self,
        params: Params,
        controller: Controller,
        rate_hz: float,
        inbox: Inbox,
        processor: CommandProcessor,
        supervisor: Supervisor,
        sessions: Sessions,
        journal: Journal,
        outputs: LoopOutputs,
        sim: AnySimulator | None = None,
        sim_truth: bool | None = None,
        devices: Callable[[], m.DevicesView] | None = None,
        record_rate_hz: float = 50.0,
        record_ground_rate_hz: float = 5.0,
        alerts: AlertLog | None = None,
        record_space_min_s: float = 0.0,
        record_space_refuse: bool = False,
    ) -> None:
        """``record_space_min_s``: a take-off with room for less flight record than this is warned
        about, or with ``record_space_refuse`` refused (0: no check)."""
        self.params = params
        self.controller = controller
        self.ticker = Ticker(rate_hz)
        self.inbox = inbox
        self.processor = processor
        self.supervisor = supervisor
        self.sessions = sessions
        self.journal = journal
        self.out = outputs
        self.sim = sim
        # The simulator's truth (and energy) describes the flight only when the simulator flies it.
        self.sim_truth = (sim is not None) if sim_truth is None else sim_truth
        self.devices = devices
        #: the core's alert list, fed every snapshot (a critical level of one tick is latched)
        self.alerts = alerts if alerts is not None else AlertLog()
        self.worker = DeviceWorker()
        self.record_rate_hz = record_rate_hz
        self.record_ground_rate_hz = record_ground_rate_hz
        self.record_space_min_s = record_space_min_s
        self.record_space_refuse = record_space_refuse
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._snapshot: m.Snapshot | None = None
        self._cond = threading.Condition()
        self._seq = 0
        # this start of the flight core, in every snapshot: a client tells a restart by it
        self.boot_id = uuid.uuid4().hex
        self._last: TickResult | None = None
        self._dev_cache: tuple[float, m.DevicesView | None] = (-1.0, None)
        self._next_record = 0.0
        self.on_thread_start: Callable[[], str] | None = None  # the core raises the loop's priority here
        self.failed_ticks = 0

    @property
    def rate_hz(self) -> float:
        return self.ticker.rate_hz

    @property
    def period_s(self) -> float:
        return self.ticker.period_s

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._publish(self.controller.tick(0.0))
        self._thread = threading.Thread(target=self._run, name="pliant-control-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self.worker.stop()
        # Anything still waiting is answered, never left hanging (and never applied).
        for cmd in self.inbox.drain():
            self.out.answer(
                cmd,
                m.Outcome(id=cmd.id, ok=False, status=503, message="not applied: the flight core stopped"),
            )

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> m.Snapshot:
        assert self._snapshot is not None, "loop not started"
        return self._snapshot

    def wait_snapshot(self, after_seq: int, timeout: float = 1.0) -> m.Snapshot:
        """Block until a snapshot newer than ``after_seq`` is published (for threads and tests)."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._snapshot is not None and self._snapshot.seq > after_seq, timeout
            )
        return self.snapshot()

    def jitter_samples(self) -> list[float]:
        return self.ticker.jitter_samples()

    # --- the loop -------------------------------------------------------------------------------

    def _run(self) -> None:
        if self.on_thread_start is not None:
            self.ticker.priority = self.on_thread_start()
        tk = self.ticker
        tk.start()
        sim_t0 = self.sim.t if self.sim is not None else 0.0
        while not self._stop.is_set():
            start, _dt = tk.wait()
            try:
                self._tick(start, sim_t0)
            except Exception as exc:  # the loop must keep running; make it visible (rate-limited)
                self.failed_ticks += 1
                if self.failed_ticks in (1, 10, 100) or self.failed_ticks % 1000 == 0:
                    log.exception("control tick failed (%d so far)", self.failed_ticks)
                    self.journal.warn(f"control tick failed ({self.failed_ticks} so far): {exc}")
            tk.done(start)

    def _tick(self, start: float, sim_t0: float) -> None:
        now = time.monotonic()
        # Protections first: the supervisor evaluates what the last tick saw (a critical level of
        # one tick included), then the commands are admitted against the protection now in force.
        self.supervisor.step(now, self._last)
        answers = self._apply(now)
        t_sent = 0.0
        try:
            if self.sim is not None:
                self.sim.advance_to(sim_t0 + (start - self.ticker.t_origin))
            landings = self.controller.landings
            r = self.controller.tick(self.ticker.period_s)
            t_sent = time.monotonic()  # the actuator commands have gone to the devices
            self._last = r
            if self.controller.landings != landings:
                self.journal.info("landed: references reset (pitch 0, arm centred, compensation on)")
            self._publish(r)
        finally:
            # Applied commands keep their outcomes even when the rest of the tick raised: they
            # were applied (to the targets), only the tick that was to send them failed.
            for cmd, o in answers:
                if o.ok:
                    o = (
                        msgspec.structs.replace(o, t_applied=t_sent)
                        if t_sent
                        else msgspec.structs.replace(
                            o,
                            warnings=(
                                *o.warnings,
                                "applied, but the control tick that was to send it failed",
                            ),
                        )
                    )
                self._log_outcome(cmd, o)
                self.out.answer(cmd, o)

    def _log_outcome(self, cmd: m.Command, o: m.Outcome) -> None:
        """The journal (and so the alert list, with the true time) says who armed, took off,
        landed, reset the kill, and every refusal of a single command (a click, a script's call):
        an operator reads them back after a reload. Stream frames are not logged (20 Hz; a
        protection that refuses them is its own alert)."""
        if cmd.stream or isinstance(cmd, _UNLOGGED):
            return
        name = _VEHICLE.get(type(cmd))
        who = self.sessions.who(cmd.session)
        if o.ok:
            if name:
                self.journal.info(f"{name} ({who}): {o.message or 'done'}")
            return
        what = name or type(cmd).__name__
        self.journal.say("warning" if name else "info", f"{what} refused ({who}): {o.message}"[:300])

    def _apply(self, now: float) -> list[tuple[m.Command, m.Outcome]]:
        targets, cmds = self.inbox.take()
        answers: list[tuple[m.Command, m.Outcome]] = []
        for cmd in (*targets, *cmds):
            if now > cmd.deadline:
                answers.append((cmd, expired(cmd, now)))
                continue
            if isinstance(cmd, m.ResetLoopStats):
                try:
                    authority.check(cmd, self.sessions, self.supervisor.protection())
                except authority.Refused as exc:
                    answers.append((cmd, refused(cmd, CommandError(str(exc), exc.status, exc.refusal))))
                    continue
                self.ticker.reset()
                answers.append((cmd, m.Outcome(id=cmd.id, ok=True, message="loop statistics reset")))
                continue
            short = self._record_room_short() if isinstance(cmd, m.Takeoff) else ""
            if short and self.record_space_refuse:
                why = f"{short}: take-off refused (record_space_refuse_takeoff)"
                answers.append((cmd, m.Outcome(id=cmd.id, ok=False, status=409, message=why)))
                continue
            try:
                res = self.processor.apply(cmd)
            except CommandError as exc:
                answers.append((cmd, refused(cmd, exc)))
                continue
            if short and not isinstance(res, Deferred):  # taking off: told everyone, and the caller
                self.journal.warn(short)
                res.warnings.append(short)
            if isinstance(res, Deferred):
                if not self.worker.submit(cmd, res):
                    self.processor.arming = False
                    answers.append(
                        (cmd, m.Outcome(id=cmd.id, ok=False, status=503, message="device worker busy"))
                    )
                continue
            answers.append((cmd, outcome_of(cmd, res)))
        for cmd, d, result, err in self.worker.completed():
            self.processor.arming = False
            if err is not None:
                answers.append((cmd, refused(cmd, err)))
                continue
            try:
                answers.append((cmd, outcome_of(cmd, d.then(result))))
            except CommandError as exc:
                answers.append((cmd, refused(cmd, exc)))
        return answers

    def _record_room_short(self) -> str:
        """A sentence when the flight record has room for less than ``record_space_min_s``, else ""."""
        rec = self.journal.recorder
        if rec is None or self.record_space_min_s <= 0:
            return ""
        room = rec.room_s(self.record_rate_hz, STATE_BYTES_GUESS)
        if room is None or room >= self.record_space_min_s:
            return ""
        return (
            f"records: room for {room / 60:.1f} min of flight record in {rec.directory} "
            f"({describe_free(rec.directory)}), less than the {self.record_space_min_s / 60:.0f} min "
            "asked for (record_space_min_minutes): free space before a long flight"
        )

    def _arm_ref_view(self) -> m.ArmRefChangeView:
        """The controller's last change of the arm's reference, as a view (made once per change)."""
        c = self.controller.arm_ref_change
        v = getattr(self, "_arm_ref_cache", None)
        if v is None or v.seq != c.seq:
            v = m.ArmRefChangeView(seq=c.seq, by=c.by, origin=c.origin, text=c.text)  # type: ignore[arg-type]
            self._arm_ref_cache = v
        return v

    def _devices_view(self) -> m.DevicesView | None:
        """Driver status (refreshed at 2 Hz: it walks the drivers' event lists)."""
        if self.devices is None:
            return None
        now = time.monotonic()
        t, cached = self._dev_cache
        if now - t > 0.5:
            try:
                cached = self.devices()
            except Exception as exc:  # status must never stop the loop
                cached = m.DevicesView(flight="?", arm="?", error=str(exc))
            self._dev_cache = (now, cached)
        if cached is not None and self._last is not None:
            cached = msgspec.structs.replace(cached, arm_bus_hz=self._last.arm.cycle_hz)
        return cached

    def _publish(self, r: TickResult) -> None:
        self._seq += 1
        now = time.monotonic()
        sim_truth = surface = energy = None
        if self.sim is not None and self.sim_truth:
            sim_truth = self.sim.truth()
            surface = self.sim.config.surface
            energy = self.sim.energy_Wh
        rec = self.journal.recorder
        ks = self.controller.kill_switch
        parts = Parts(
            seq=self._seq,
            boot_id=self.boot_id,
            mono_time=now,
            wall_time=time.time(),
            loop=self.ticker.cached_stats(),
            safety=self.supervisor.view(),
            teleop=self.sessions.teleop_view(now),
            control=self.sessions.control_view(),
            operator_link=self.out.operator_link(now),
            warnings=self.journal.warnings(),
            recorder=rec.view() if rec is not None else None,
            devices=self._devices_view(),
            sim_truth=sim_truth,
            sim_surface=surface,
            energy_used_Wh=energy,
            killed=ks.latched,
            kill_reason=ks.reason,
            mission=self.out.mission(),
            alerts=self.alerts.view(),
            arm_ref_change=self._arm_ref_view(),
        )
        snap = build_snapshot(r, self.controller.targets, self.params, parts)
        self.alerts.update(snap, now)
        view = self.alerts.view()
        if view != snap.alerts:
            snap = msgspec.structs.replace(snap, alerts=view)
        self._snapshot = snap
        with self._cond:
            self._cond.notify_all()
        self.out.publish(snap)
        if rec is not None and now >= self._next_record:
            rate = self.record_rate_hz if self.controller.phase in FLYING else self.record_ground_rate_hz
            self._next_record = now + 1.0 / rate
            rec.rate_hz = rate
            rec.record("/state", snap)
