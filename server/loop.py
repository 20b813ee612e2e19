"""The fixed-rate control loop: the only owner of the clock.

One thread runs at ``control_rate_hz``: it applies the operator's queued commands, advances the
simulator to the wall clock (simulator backend), runs one :class:`pliant.server.controller.Controller` tick
(pose control + allocation + coupling + IK + folding monitor, then validated commands to the
backends) and publishes an immutable :class:`Snapshot`. Everything else (HTTP, websockets, the viser
UI, missions) only submits commands and reads snapshots.

A thread rather than an asyncio task: asyncio's timers have millisecond granularity, and the loop's
period jitter is a product figure (measured and exposed in every snapshot). The thread sleeps to
just before its deadline, then spins the last ~0.3 ms.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pliant.control import _fast
from pliant.control.battery import flight_time_min, remaining_time_s
from pliant.control.params import Params
from pliant.hardware.sim import Simulator
from pliant.server.controller import Controller, Phase, TickResult
from pliant.server.jsonsafe import json_safe
from pliant.server.safety import SafetyActions, SafetyConfig, SafetyInputs, SafetyState, evaluate

log = logging.getLogger("pliant.loop")
V3 = tuple[float, float, float]


@dataclass(frozen=True)
class LoopStats:
    rate_hz: float
    ticks: int
    period_mean_ms: float
    jitter_p50_ms: float
    jitter_p99_ms: float
    jitter_max_ms: float
    overruns: int
    tick_cost_p50_ms: float


@dataclass(frozen=True)
class Snapshot:
    """Everything the UI and the API show, at one tick. Immutable: readers never see a half update."""

    seq: int
    t_s: float
    wall_time: float
    phase: str
    armed: bool
    landed: bool
    link: str
    p_WB: V3
    v_WB: V3
    q_WB: tuple[float, float, float, float]
    euler_deg: V3
    body_ref: V3
    pitch_ref_deg: float
    yaw_ref_deg: float
    compensate: bool
    p_DE_ref: V3
    p_DE_cmd: V3
    p_DE_meas: V3 | None
    theta_meas: V3
    theta_cmd: V3 | None
    arm_clamped: bool
    arm_reason: str
    ee_W: V3 | None
    ee_ref_W: V3
    stiffness_N_per_m: float | None
    arm_height_mm: float | None
    folding: dict[str, Any] | None
    contact_force_D: V3
    actuators: dict[str, Any]
    battery: dict[str, Any]
    servos: list[dict[str, Any]]
    loop: LoopStats
    teleop: dict[str, Any]
    warnings: tuple[str, ...]
    safety: dict[str, Any]
    error: str
    sim: dict[str, Any] | None
    devices: dict[str, Any] | None = None
    arm_torque_enabled: bool = True

    def as_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        d = asdict(self)
        return json_safe(d)

    def as_json(self) -> str:
        """The snapshot as JSON, encoded once and shared by every reader (20 subscribers at 30 Hz
        would otherwise re-encode it 600 times a second)."""
        cached = self.__dict__.get("_json")
        if cached is None:
            import json

            cached = json.dumps(self.as_dict(), separators=(",", ":"))
            object.__setattr__(self, "_json", cached)
        return cached


class ControlLoop:
    """Runs the controller at a fixed rate in its own thread."""

    def __init__(
        self,
        params: Params,
        controller: Controller,
        rate_hz: float,
        sim: Simulator | None = None,
        deadman_s: float = 0.5,
        safety_config: SafetyConfig | None = None,
        sim_truth: bool | None = None,
        devices: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.params = params
        # The simulator's truth (and energy) describes the flight only when the simulator flies it.
        self.sim_truth = (sim is not None) if sim_truth is None else sim_truth
        self.devices = devices
        self.controller = controller
        self.sim = sim
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.deadman_s = deadman_s
        self._cmds: queue.SimpleQueue[tuple[Callable[[Controller], Any], concurrent.futures.Future[Any]]] = (
            queue.SimpleQueue()
        )
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._snapshot: Snapshot | None = None
        self._seq = 0
        self._jitter: deque[float] = deque(maxlen=5000)
        self._cost: deque[float] = deque(maxlen=5000)
        self._overruns = 0
        self._ticks = 0
        self._t_start = 0.0
        self._snapshot_event = threading.Condition()
        self.warnings: deque[str] = deque(maxlen=20)
        self.teleop_last: float | None = None
        self.safety_config = safety_config or SafetyConfig(deadman_s=deadman_s)
        self.safety_state = SafetyState.NOMINAL
        self.safety_reason = ""
        self.safety_log: deque[tuple[float, str, str, str]] = deque(maxlen=200)
        self.back_off_m = 0.2
        self.retract_torque_fraction = 0.3
        self._last_tick: TickResult | None = None
        self._link_lost_since: float | None = None
        self._fold_clear_since: float | None = None
        from pliant.control.delta import home_position

        self._home = tuple(home_position(params.delta).tolist())
        self.on_tick: list[Callable[[Snapshot], None]] = []
        self._stats_cache: LoopStats | None = None
        self.recorder: Any = None  # server/recorder.py FlightRecorder, when recording

    # --- lifecycle ------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        # Python threads switch every 5 ms by default: a request handler could hold the GIL that long.
        # 0.2 ms keeps the loop within its 1 ms jitter budget with ten viser viewers (docs/benchmarks.md).
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0002))
        self._stop.clear()
        self._snapshot = self._build(self.controller.tick(0.0), 0.0)
        self._thread = threading.Thread(target=self._run, name="pliant-control-loop", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        # Anything still queued fails clearly instead of hanging its caller.
        while True:
            try:
                _, fut = self._cmds.get_nowait()
            except queue.Empty:
                break
            if not fut.done():
                fut.set_exception(RuntimeError("control loop stopped"))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- interface for the rest of the server -----------------------------------------------------

    def submit(self, fn: Callable[[Controller], Any]) -> concurrent.futures.Future[Any]:
        """Run ``fn(controller)`` on the loop thread before the next tick; the future has its result."""
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        if not self.running:
            fut.set_exception(RuntimeError("control loop is not running"))
            return fut
        self._cmds.put((fn, fut))
        return fut

    def snapshot(self) -> Snapshot:
        assert self._snapshot is not None, "loop not started"
        return self._snapshot

    def wait_snapshot(self, after_seq: int, timeout: float = 1.0) -> Snapshot:
        """Block until a snapshot newer than ``after_seq`` is published (for threads and tests)."""
        with self._snapshot_event:
            self._snapshot_event.wait_for(
                lambda: self._snapshot is not None and self._snapshot.seq > after_seq, timeout
            )
        return self.snapshot()

    def jitter_samples(self) -> list[float]:
        """A copy of the recent period-jitter samples (ms), safe from any thread."""
        for _ in range(10):
            try:
                return list(self._jitter)
            except RuntimeError:  # appended to while copying
                continue
        return []

    def warn(self, text: str) -> None:
        self.warnings.append(f"{time.strftime('%H:%M:%S')} {text}")
        log.warning(text)
        if self.recorder is not None:
            self.recorder.record("/warning", {"text": text})

    # --- the loop -------------------------------------------------------------------------------

    def _run(self) -> None:
        clock = time.perf_counter
        T = self.period_s
        t0 = clock()
        self._t_start = t0
        sim_t0 = self.sim.t if self.sim is not None else 0.0
        k = 1
        last = t0
        while not self._stop.is_set():
            deadline = t0 + k * T
            now = clock()
            if deadline - now > 0.0004:
                time.sleep(deadline - now - 0.0003)
            while clock() < deadline:
                pass
            start = clock()
            self._jitter.append(abs(start - deadline) * 1e3)
            late = start - deadline
            if late > 3 * T:  # fell behind (machine busy): restart the schedule, count it
                self._overruns += 1
                t0 = start - k * T
            dt = start - last
            last = start
            try:
                self._apply_commands()
                if self.sim is not None:
                    self.sim.advance_to(sim_t0 + (start - self._t_start))
                self._safety(start)
                r = self.controller.tick(T)
                self._last_tick = r
                snap = self._build(r, dt)
                self._snapshot = snap
                with self._snapshot_event:
                    self._snapshot_event.notify_all()
                for cb in list(self.on_tick):
                    try:
                        cb(snap)
                    except Exception:  # a listener must never stop the loop
                        log.exception("tick listener failed")
            except Exception as exc:  # the loop must keep running; make it visible
                log.exception("control tick failed")
                self.warn(f"control tick failed: {exc}")
            self._cost.append((clock() - start) * 1e3)
            self._ticks += 1
            k += 1

    def _devices(self, bus_hz: float) -> dict[str, Any] | None:
        """Driver status for the UI (refreshed at 2 Hz: it walks the drivers' event lists)."""
        if self.devices is None:
            return None
        now = time.monotonic()
        cached = getattr(self, "_dev_cache", None)
        if cached is None or now - cached[0] > 0.5:
            try:
                cached = (now, self.devices())
            except Exception as exc:  # status must never stop the loop
                cached = (now, {"error": str(exc)})
            self._dev_cache = cached
        d = dict(cached[1])
        d["arm_bus_hz"] = bus_hz
        return d

    def _apply_commands(self) -> None:
        while True:
            try:
                fn, fut = self._cmds.get_nowait()
            except queue.Empty:
                return
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn(self.controller))
                except BaseException as exc:
                    fut.set_exception(exc)

    def _safety(self, now: float) -> None:
        """Evaluate the failsafe state machine (server/safety.py) and apply its actions once, on entry."""
        c = self.controller
        last = self._last_tick
        link_lost = None
        servo_fault = ""
        if last is not None:
            if last.vehicle.link.value == "lost":
                self._link_lost_since = self._link_lost_since or now
                link_lost = now - self._link_lost_since
            else:
                self._link_lost_since = None
            bad = [s_.fault or "fault" for s_ in last.arm.servos if not s_.ok]
            servo_fault = ", ".join(sorted(set(bad)))
        fold_level = "ok"
        if last is not None and last.out is not None and last.out.folding is not None:
            fold_level = last.out.folding.level
        if fold_level == "critical":
            self._fold_clear_since = None
        elif self._fold_clear_since is None:
            self._fold_clear_since = now
        inputs = SafetyInputs(
            t_s=now,
            link_lost_for_s=link_lost,
            servo_fault=servo_fault,
            arm_can_move=not servo_fault
            or all(f in ("overheating", "voltage") for f in servo_fault.split(", ")),
            fold_level=fold_level,
            fold_clear_for_s=(now - self._fold_clear_since) if self._fold_clear_since is not None else 0.0,
            teleop_age_s=(now - self.teleop_last) if self.teleop_last is not None else None,
            kill_requested=c.phase == Phase.KILLED,
            flying=c.phase in (Phase.FLYING, Phase.TAKEOFF, Phase.LANDING),
        )
        new, act, why = evaluate(self.safety_state, inputs, self.safety_config)
        if why is None:
            return
        old = self.safety_state
        self.safety_state = new
        self.safety_reason = why
        self.safety_log.append((time.time(), old.value, new.value, why))
        if self.recorder is not None:
            self.recorder.record("/safety", {"from": old.value, "to": new.value, "reason": why})
        self.warn(f"safety {old.value} -> {new.value}: {why}")
        if old == SafetyState.ARM_RETRACT and new != SafetyState.ARM_RETRACT:
            limit = getattr(c.arm, "limit_torque", None)
            if limit is not None:
                limit(1.0)  # the retract's torque limit ends with it
        self._apply_safety(act)

    def _apply_safety(self, act: SafetyActions) -> None:
        c = self.controller
        if act.kill:
            c.kill()
            return
        vs = c.flight.read_state()
        if act.land and c.phase in (Phase.FLYING, Phase.TAKEOFF):
            c.land()
        if act.hold_body and c.phase == Phase.FLYING:
            c.set_targets(p_WB=vs.p_WB)
        if act.back_off and c.phase == Phase.FLYING:
            yaw = c.targets.yaw
            p = vs.p_WB
            c.set_targets(
                p_WB=(p[0] - self.back_off_m * math.cos(yaw), p[1] - self.back_off_m * math.sin(yaw), p[2])
            )
        if act.retract_arm:
            c.set_targets(p_DE=self._home)
            limit = getattr(c.arm, "limit_torque", None)
            if limit is not None and self.safety_state == SafetyState.ARM_RETRACT:
                limit(self.retract_torque_fraction)
        if act.torque_off:
            c.arm.set_torque(False)

    # --- snapshots ------------------------------------------------------------------------------

    def stats(self) -> LoopStats:
        j = sorted(self._jitter)
        c = sorted(self._cost)

        def q(a: list[float], f: float) -> float:
            return a[min(len(a) - 1, int(f * len(a)))] if a else 0.0

        elapsed = time.perf_counter() - self._t_start if self._ticks else 0.0
        return LoopStats(
            self.rate_hz,
            self._ticks,
            1e3 * elapsed / self._ticks if self._ticks else 0.0,
            q(j, 0.5),
            q(j, 0.99),
            j[-1] if j else 0.0,
            self._overruns,
            q(c, 0.5),
        )

    def _cached_stats(self) -> LoopStats:
        # Sorting the jitter window costs ~1 ms: refresh the statistics ten times a second.
        if self._stats_cache is None or self._ticks % max(1, int(self.rate_hz / 10)) == 0:
            self._stats_cache = self.stats()
        return self._stats_cache

    def _build(self, r: TickResult, dt: float) -> Snapshot:
        P = self.params
        c = self.controller
        vs, ast, out = r.vehicle, r.arm, r.out
        tg = c.targets
        self._seq += 1
        R = _fast.quat_to_mat(vs.q_WB)
        eul = tuple(math.degrees(a) for a in _fast.euler_of(R))
        p_meas = out.p_DE_meas if out is not None else None
        mount = P.mount
        p_BD, R_BD = mount.p_BD_t, mount.R_BD_t
        ee_W = None
        if p_meas is not None:
            ee_W = _fast.add(vs.p_WB, _fast.mv(R, _fast.add(p_BD, _fast.mv(R_BD, p_meas))))  # type: ignore[arg-type]
        from pliant.control.pose import reference_rotation

        Rr = reference_rotation(tg.pitch, tg.yaw)
        ee_ref = _fast.add(r.body_ref, _fast.mv(Rr, _fast.add(p_BD, _fast.mv(R_BD, tg.p_DE))))  # type: ignore[arg-type]
        z = p_meas[2] if p_meas is not None else tg.p_DE[2]
        k_now = P.stiffness.stiffness_clamped(z)
        fold = None
        if out is not None and out.folding is not None:
            f = out.folding
            fold = {
                "level": f.level,
                "knee_margin": f.knee_margin,
                "ankle_margin": f.ankle_margin,
                "mode": f.mode,
                "load_N": f.load_N,
                "knee_force_N": f.knee_force_N,
                "ankle_force_N": f.ankle_force_N,
                "compression_to_fold_mm": f.compression_to_fold_m * 1e3,
                "reason": f.reason,
            }
        act: dict[str, Any] = {}
        if out is not None:
            act = {
                "T12_N": out.T12,
                "T34_N": out.T34,
                "T5_N": out.T5,
                "alpha0_deg": math.degrees(out.alpha0),
                "alpha1_deg": math.degrees(out.alpha1),
                "omega_rad_s": list(out.omega),
                "saturated": out.saturated,
                "limited": list(out.limited),
                "sent": r.sent_actuators is not None,
            }
        m = P.vehicle.mass
        used = self.sim.energy_Wh if self.sim is not None and self.sim_truth else None
        rem_s = (
            remaining_time_s(used, m, P.battery)
            if used is not None
            else vs.battery_remaining * flight_time_min(m, P.battery) * 60
        )
        batt = {
            "voltage_V": vs.battery_V,
            "remaining": vs.battery_remaining,
            "flight_time_remaining_s": rem_s,
        }
        servos = [{"ok": s.ok, "fault": s.fault, "temperature_C": s.temperature_C} for s in ast.servos]
        sim = None
        if self.sim is not None and self.sim_truth:
            tr = self.sim.truth()
            surf = self.sim.config.surface
            sim = {
                "p_WB_true": tr.p_WB,
                "ee_W_true": tr.p_WE,
                "contact_force_N": tr.contact_normal_N,
                "ft_force_N": tr.ft_normal_N,
                "folded": tr.folded,
                "surface": None if surf is None else {"point_W": surf.point_W, "normal_W": surf.normal_W},
            }
        teleop = {
            "active": self.teleop_last is not None,
            "deadman_tripped": self.safety_state == SafetyState.TELEOP_HOLD,
        }
        height_mm = z * 1e3
        return Snapshot(
            self._seq,
            vs.t_s,
            time.time(),
            r.phase.value,
            vs.armed,
            vs.landed,
            vs.link.value,
            vs.p_WB,
            vs.v_WB,
            vs.q_WB,
            eul,
            r.body_ref,
            math.degrees(tg.pitch),
            math.degrees(tg.yaw),
            tg.compensate,
            tg.p_DE,
            out.p_DE_cmd if out else tg.p_DE,
            p_meas,
            ast.theta,
            out.theta_cmd if out else None,
            out.arm_clamped if out else False,
            out.arm_reason if out else "",
            ee_W,
            ee_ref,
            k_now,
            height_mm,
            fold,
            out.f_contact_D if out else (0.0, 0.0, 0.0),
            act,
            batt,
            servos,
            self._cached_stats(),
            teleop,
            tuple(self.warnings),
            {"state": self.safety_state.value, "reason": self.safety_reason},
            r.error,
            sim,
            self._devices(ast.cycle_hz),
            ast.torque_enabled,
        )
