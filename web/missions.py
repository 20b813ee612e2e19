"""Scripted missions: a JSON document of steps, run by the web front, with progress, a log and abort.

A mission is the one owner of the vehicle while it runs: the flight core refuses other sources'
targets and take-offs (409, naming the mission) and lets through only the commands that end it —
land, disarm, kill — after which the mission ends ("landed by the operator"). Any failsafe (the
safety state leaving nominal) ends it too. An abort ends in the mission's safe state (``on_abort``):
``retract`` (arm to mid-range, body backed off the surface, hold) or ``land``.

Steps express an inspection task: ``takeoff`` (skipped when already flying), ``goto`` (body),
``ee_move`` (the end effector, in the world, as an offset in the world, or in the arm's frame),
``set_pitch``, ``set_arm`` (height or stiffness; a lateral offset is kept), ``approach`` (forward
until the contact force, ending within ``margin_N`` of it), ``push`` (to a force and hold it, or the
paper's pushes: raise the stiffness or push with the base, stopping at a folding level), ``hold``,
``retract``, ``land``. Every step's outcome is recorded (``steps``), and with ``log_rate_hz`` the
mission samples force, end-effector error and stiffness into a log (``GET /api/missions/{id}/log``).

Missions are kept in the state directory (``missions.json``): after a restart they are still there
(one that was running is ``interrupted``) and ids are never reused.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Literal, cast

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, model_validator

from pliant.server import messages as msgs
from pliant.web.commands import CommandError, Commands

log = logging.getLogger("pliant.missions")

# Strict: numbers are numbers ("1" and true are refused), finite ones.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
FLYING = ("takeoff", "flying", "landing")


class _Step(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    timeout_s: Finite = Field(60.0, gt=0, le=3600, description="the step fails after this long")


class TakeoffStep(_Step):
    type: Literal["takeoff"] = Field(description="the step's type")
    altitude_m: Finite = Field(1.0, gt=0, le=20, description="take-off altitude above the ground, m")


class GotoStep(_Step):
    type: Literal["goto"] = Field(description="the step's type")
    p_WB_m: Vec3 = Field(validation_alias=AliasChoices("p_WB_m", "p_WB"), description="body position, NED, m")
    tolerance_m: Finite = Field(0.05, gt=0, le=5, description="reached when the body is this close, m")


class EeMoveStep(_Step):
    type: Literal["ee_move"] = Field(description="the step's type")
    p_m: Vec3 = Field(description="the end-effector target (m) in ``frame``")
    frame: Literal["world", "world_offset", "arm"] = Field(
        "world",
        description="world: p_WE; world_offset: added to the current end-effector reference; arm: p_DE",
    )
    mode: Literal["auto", "arm", "body"] = Field("arm", description="world frames: what moves to reach it")
    tolerance_m: Finite = Field(0.005, gt=0, le=1, description="reached when the end effector is this close")
    settle_s: Finite = Field(0.5, ge=0, le=60, description="and has stayed there this long")


class SetPitchStep(_Step):
    type: Literal["set_pitch"] = Field(description="the step's type")
    pitch_deg: Finite = Field(ge=-60, le=60, description="body pitch reference, deg")
    settle_s: Finite = Field(2.0, ge=0, le=60, description="then wait this long, s")


class SetArmStep(_Step):
    type: Literal["set_arm"] = Field(description="the step's type")
    height_mm: Finite | None = Field(None, description="arm height along z_D, mm")
    k_N_per_m: Finite | None = Field(None, description="or a stiffness, N/m")
    settle_s: Finite = Field(1.0, ge=0, le=60, description="then wait this long, s")

    @model_validator(mode="after")
    def _one(self) -> SetArmStep:
        if (self.height_mm is None) == (self.k_N_per_m is None):
            raise ValueError("set_arm takes height_mm or k_N_per_m (one of them)")
        return self


class ApproachStep(_Step):
    type: Literal["approach"] = Field(description="the step's type")
    speed_m_s: Finite = Field(
        0.05, gt=0, le=0.3, description="forward speed of the body reference until contact"
    )
    contact_N: Finite = Field(0.3, gt=0, le=10, description="the contact force to end at")
    margin_N: Finite = Field(0.15, gt=0, le=5, description="end within this of contact_N")
    max_distance_m: Finite = Field(
        1.0, gt=0, le=5, description="the step fails after moving this far without contact, m"
    )


class PushStep(_Step):
    type: Literal["push"] = Field(description="the step's type")
    force_N: Finite | None = Field(None, gt=0, le=20, description="push to this contact force and hold it")
    hold_s: Finite = Field(3.0, ge=0, le=600, description="hold force_N (within tolerance_N) this long")
    tolerance_N: Finite = Field(
        0.2,
        gt=0,
        le=5,
        description="the band around force_N the hold counts in, and the peak allowed above it, N",
    )
    stiffness_to_N_per_m: Finite | None = Field(
        None, description="or raise the stiffness to this (paper's push)"
    )
    ramp_s: Finite = Field(20.0, gt=0, le=600, description="the stiffness ramp's duration, s")
    base_speed_m_s: Finite = Field(0.0, ge=0, le=0.2, description="or push further with the base")
    duration_s: Finite = Field(20.0, gt=0, le=600, description="the paper's pushes: at most this long")
    stop_at: Literal["caution", "critical"] | None = Field(
        None,
        description="end the push (a result, not a failure) when the fold margins (knee, ankle) reach this"
        " level; a caution near a joint limit or the workspace boundary does not end it",
    )
    max_force_N: Finite = Field(6.0, gt=0, le=50, description="a limit: above it the mission aborts")

    @model_validator(mode="after")
    def _mode(self) -> PushStep:
        modes = (self.force_N is not None) + (
            self.stiffness_to_N_per_m is not None or self.base_speed_m_s > 0
        )
        if modes != 1:
            raise ValueError("push takes force_N, or stiffness_to_N_per_m and/or base_speed_m_s")
        if self.force_N is not None and self.force_N >= self.max_force_N:
            raise ValueError(f"force_N {self.force_N} must be below max_force_N {self.max_force_N}")
        return self


class HoldStep(_Step):
    type: Literal["hold"] = Field(description="the step's type")
    duration_s: Finite = Field(1.0, ge=0, le=600, description="hold the position this long, s")


class RetractStep(_Step):
    type: Literal["retract"] = Field(description="the step's type")
    back_off_m: Finite = Field(0.2, ge=0, le=2, description="back the body off the surface this far, m")


class LandStep(_Step):
    type: Literal["land"] = Field(description="the step's type")


Step = Annotated[
    TakeoffStep
    | GotoStep
    | EeMoveStep
    | SetPitchStep
    | SetArmStep
    | ApproachStep
    | PushStep
    | HoldStep
    | RetractStep
    | LandStep,
    Field(discriminator="type"),
]


class MissionSpec(BaseModel):
    """A mission document."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field("mission", max_length=100, description="a name, for the journal and the record")
    steps: list[Step] = Field(min_length=1, max_length=200, description="the steps, run in order")
    abort_on: Literal["critical", "caution", "never"] = Field(
        "critical", description="the folding level that aborts the mission (failsafes always do)"
    )
    on_abort: Literal["retract", "land"] = Field("retract", description="the safe state an abort ends in")
    log_rate_hz: Finite = Field(
        0.0, ge=0, le=50, description="sample force, end-effector error, stiffness (0: off)"
    )


@dataclass
class MissionStatus:
    id: str
    name: str
    state: str = "pending"  # pending, running, aborting, done, aborted, failed, interrupted
    step_index: int = -1
    step_type: str = ""
    step_progress: float = 0.0
    progress: float = 0.0  # of the whole mission: 1.0 when done
    message: str = ""
    result: str = ""
    started_at: float | None = None
    ended_at: float | None = None
    log: list[str] = field(default_factory=list)
    steps: list[dict[str, Any]] = field(default_factory=list)
    n_steps: int = 0
    spec: dict[str, Any] = field(default_factory=dict)
    samples: list[dict[str, Any]] = field(default_factory=list, repr=False)
    n_samples: int = 0  # the log's length once its rows live only on disk

    ENDED = ("done", "aborted", "failed", "interrupted")

    def as_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("samples", "n_samples")}
        d = copy.deepcopy(d)  # the log rows are not copied (they can be many)
        d["samples"] = len(self.samples) or self.n_samples
        return d

    def view(self) -> msgs.MissionView:
        return msgs.MissionView(
            id=self.id, name=self.name, state=cast(msgs.MissionState, self.state), step_index=self.step_index,
            step_type=self.step_type, progress=self.progress, message=self.message,
        )  # fmt: skip


class MissionAbort(Exception):
    """The mission ends now, in its safe state (``safe``: False when a failsafe already acts)."""

    def __init__(self, reason: str, safe_action: bool = True) -> None:
        super().__init__(reason)
        self.safe_action = safe_action


class MissionInterrupted(Exception):
    """The server is stopping (its shutdown landing has begun, or the web front stops): the mission
    ends ``interrupted``, the state a restart reports for it, and the failsafe lands."""


class StepFailed(Exception):
    """A step could not do what it says (a timeout, no contact): the mission fails, safely."""


class MissionStore:
    """Missions on disk (``missions.json`` in the state directory); None: in memory only."""

    KEEP = 200  # missions listed (in memory and on disk); older ones are forgotten
    KEEP_LOGS = 5  # ended missions whose log rows stay in memory (the rest: on disk, or dropped)

    def __init__(self, directory: str | Path | None) -> None:
        self.dir = Path(directory).expanduser() if directory else None
        self.next_id = 1
        self.missions: dict[str, MissionStatus] = {}
        if self.dir is not None:
            self._load()

    def _load(self) -> None:
        assert self.dir is not None
        p = self.dir / "missions.json"
        if not p.is_file():
            return
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            log.warning("missions: cannot read %s (%s); starting a new list", p, exc)
            bak = p.with_suffix(".json.bad")
            os.replace(p, bak)
            return
        self.next_id = int(doc.get("next_id", 1))
        for d in doc.get("missions", []):
            n = d.get("samples", 0)
            d = {k: v for k, v in d.items() if k in MissionStatus.__dataclass_fields__ and k != "samples"}
            st = MissionStatus(**d)
            st.n_samples = n if isinstance(n, int) else 0
            if st.state not in MissionStatus.ENDED:
                st.state = "interrupted"
                st.message = "the web front restarted while this mission ran (the flight core held or landed)"
                st.ended_at = st.ended_at or time.time()
            self.missions[st.id] = st

    def new_id(self) -> str:
        mid = f"m{self.next_id}"
        self.next_id += 1
        self.save()
        return mid

    def save(self) -> None:
        if self.dir is None:
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        kept = list(self.missions.values())[-self.KEEP :]
        doc = {"next_id": self.next_id, "missions": [st.as_dict() for st in kept]}
        tmp = self.dir / "missions.json.tmp"
        tmp.write_text(json.dumps(doc, default=str))
        os.replace(tmp, self.dir / "missions.json")

    def save_log(self, st: MissionStatus) -> None:
        if self.dir is None or not st.samples:
            return
        d = self.dir / "missions"
        d.mkdir(parents=True, exist_ok=True)
        (d / f"{st.id}.json").write_text(json.dumps(st.samples))

    def prune(self) -> None:
        """Bound what the front holds: ended missions beyond ``KEEP`` are forgotten, and the log
        rows of all but the last ``KEEP_LOGS`` ended missions leave memory (they were written to
        the state directory when the mission ended; without one, they are dropped)."""
        ended = [m for m in self.missions.values() if m.state in MissionStatus.ENDED]
        for m in ended[: -self.KEEP_LOGS]:
            if m.samples:
                m.n_samples = len(m.samples) if self.dir is not None else 0
                m.samples = []
        for m in ended[: max(0, len(self.missions) - self.KEEP)]:
            del self.missions[m.id]

    def load_log(self, mid: str) -> list[dict[str, Any]]:
        st = self.missions.get(mid)
        if st is not None and st.samples:
            return st.samples
        if self.dir is None:
            return []
        p = self.dir / "missions" / f"{mid}.json"
        return json.loads(p.read_text()) if p.is_file() else []


class MissionRunner:
    """Runs at most one mission at a time, as an asyncio task on the front's event loop."""

    POLL_S = 0.02  # 50 Hz: the contact steps regulate the force at this rate
    #: push/approach: the force regulator's closed-loop bandwidth, 1/s (see :meth:`_force_gain`)
    FORCE_BANDWIDTH_1_S = 2.0
    MAX_PUSH_SPEED_M_S = 0.03
    #: the regulated force is the mean of the estimate's last checks (0.1 s at 50 Hz): the servo
    #: currents' estimate is noisy near full extension (+-0.27 N about the true force at 290 N/m,
    #: +-0.1 N at 200 N/m); the mean of 5 halves that, for 40 ms of delay (5 deg of phase at 2 1/s)
    FORCE_MEAN_CHECKS = 5

    def __init__(self, commands: Commands, state_dir: str | Path | None = None) -> None:
        self._base = commands
        #: the running mission's commands carry its own principal (its session in the core)
        self.commands = commands
        self._sid = 0
        self._held = False
        self.store = MissionStore(state_dir)
        self.missions = self.store.missions
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._abort: dict[str, str] = {}
        self._own_land = False
        self._flown = False
        self._allow_level: str | None = None
        self._last_pub = 0.0
        self._bias = 0.0  # the contact estimate's free-air level (from the last approach)
        self._recent: list[float] = []  # the force regulator's last estimates (FORCE_MEAN_CHECKS)
        self._stopping = False  # the web front stops: a running mission is interrupted

    @property
    def active(self) -> MissionStatus | None:
        for m in self.missions.values():
            if m.state in ("pending", "running", "aborting"):
                return m
        return None

    async def start(self, spec: MissionSpec, starter: int = 0) -> MissionStatus:
        """Start ``spec`` on behalf of principal ``starter`` (default: the script principal). The
        core opens the mission's own session, which holds control until the mission ends (then the
        starter has it back); it refuses when the starter may not command or a protection is in
        force (a mission never starts into a hold)."""
        if self.active is not None:
            raise CommandError(f"mission {self.active.id} is running: abort it first", 409)
        mid = self.store.new_id()
        lk = self._base.link
        o = await lk.call(
            msgs.OpenSession, label=f"mission {mid} ({spec.name[:30]})", role="mission",
            session=starter or self._base.session,
        )  # fmt: skip
        if not o.ok:
            raise CommandError(f"mission not started: {o.message}", o.status, o.refusal)
        if self.active is not None:  # another start won the race while the core answered
            lk.send(
                msgs.CloseSession(
                    id=lk.next_id(), deadline=time.monotonic() + 5.0, session=int(o.applied.session or 0)
                )
            )
            raise CommandError(f"mission {self.active.id} is running: abort it first", 409)
        self._sid = int(o.applied.session or 0)
        self._held = False
        self.commands = self._base.as_principal(self._sid, "mission")
        st = MissionStatus(mid, spec.name, n_steps=len(spec.steps), spec=spec.model_dump())
        self.missions[st.id] = st
        self._publish(st)
        task = asyncio.get_running_loop().create_task(self._run(spec, st))
        self._tasks[st.id] = task
        mid = st.id
        task.add_done_callback(lambda _t: self._tasks.pop(mid, None))
        return st

    def abort(self, mid: str, reason: str = "aborted by the operator") -> MissionStatus:
        st = self.missions.get(mid)
        if st is None:
            raise CommandError(f"no mission {mid}", 404)
        if st.state in ("pending", "running"):
            self._abort[mid] = reason
        return st

    async def wait_ended(self, mid: str) -> MissionStatus:
        t = self._tasks.get(mid)
        if t is not None:
            await asyncio.shield(t)
        return self.missions[mid]

    async def stop(self) -> None:
        self._stopping = True
        for mid in list(self._tasks):
            self._abort[mid] = "server stopping"
        for t in self._tasks.values():
            t.cancel()
        await asyncio.gather(*self._tasks.values(), return_exceptions=True)
        self.store.save()

    # --- plumbing ----------------------------------------------------------------------------

    def _snap(self) -> Any:
        return self.commands.link.snapshot()

    def _warn(self, text: str, severity: str = "warning") -> None:
        self.commands.link.send(msgs.Notice(text=text, severity=severity))  # type: ignore[arg-type]

    def _publish(self, st: MissionStatus | None) -> None:
        """The core shows the running mission in every snapshot, records it, and lets no other source
        move the vehicle meanwhile (pliant.server.commands)."""
        view = st.view() if st is not None and st.state not in MissionStatus.ENDED else None
        self.commands.link.send(msgs.MissionUpdate(mission=view))

    def _say(self, st: MissionStatus, text: str) -> None:
        st.log.append(text)

    def _check(self, spec: MissionSpec, st: MissionStatus) -> Any:
        """Abort conditions; returns the latest snapshot."""
        reason = self._abort.get(st.id)
        if self._stopping:
            raise MissionInterrupted("the server stopped")
        if reason:
            raise MissionAbort(reason)
        snap = self._snap()
        if snap.safety.state == "shutdown_landing":
            raise MissionInterrupted(f"the server is stopping ({snap.safety.reason})")
        if snap.killed or snap.phase == "killed":
            raise MissionAbort("the motors were killed", safe_action=False)
        c = snap.control
        if self._sid and c.holder == self._sid:
            self._held = True
        elif self._sid and self._held:  # it held control, and lost it: the operator took over
            who = f"{c.label} #{c.holder}" if c.holder else "nobody"
            raise MissionAbort(f"control taken by {who}", safe_action=False)
        if snap.safety.state != "nominal":
            raise MissionAbort(f"failsafe {snap.safety.state}: {snap.safety.reason}", safe_action=False)
        if snap.phase == "flying":
            self._flown = True
        if snap.phase == "landing" and not self._own_land:
            raise MissionAbort("landed by the operator", safe_action=False)
        if self._flown and snap.phase == "idle" and not self._own_land:
            raise MissionAbort("on the ground: landed or disarmed by the operator", safe_action=False)
        f = snap.folding
        if f is not None and spec.abort_on != "never":
            if f.level == "critical" or (spec.abort_on == "caution" and f.level == "caution"):
                if f.level != self._allow_level:
                    raise MissionAbort(f"folding {f.level}: {f.reason}")
        return snap

    async def _wait(self, spec: MissionSpec, st: MissionStatus, seconds: float, until: Any = None) -> bool:
        """Wait ``seconds`` (or until ``until(snap)``), checking aborts; True if ``until`` fired."""
        t0 = time.monotonic()
        end = t0 + seconds
        while time.monotonic() < end:
            snap = self._check(spec, st)
            if until is not None and until(snap):
                return True
            self._progress(st, (time.monotonic() - t0) / seconds if seconds > 0 else 1.0)
            await asyncio.sleep(self.POLL_S)
        return False

    def _progress(self, st: MissionStatus, step_fraction: float) -> None:
        st.step_progress = max(0.0, min(1.0, step_fraction))
        st.progress = (max(st.step_index, 0) + st.step_progress) / max(1, st.n_steps)
        now = time.monotonic()
        if now - self._last_pub > 0.25:  # the snapshot's mission field follows at 4 Hz
            self._last_pub = now
            self._publish(st)

    async def _sampler(self, spec: MissionSpec, st: MissionStatus) -> None:
        if spec.log_rate_hz <= 0:
            return
        period = 1.0 / spec.log_rate_hz
        t0 = t_next = time.monotonic()
        while True:
            # On a grid of instants t0 + k period, not a sleep of one period after each sample: a
            # late wake-up (a busy machine, this process at normal priority) shortens the next sleep
            # instead of slowing the log; instants more than a period gone are skipped, not burst.
            now = time.monotonic()
            if now - t_next >= period:
                t_next += math.floor((now - t_next) / period) * period
            await asyncio.sleep(max(0.0, t_next - now))
            t_next += period
            try:
                s = self._snap()
            except Exception:  # noqa: BLE001 - no state this instant
                continue
            if len(st.samples) < 200_000:
                st.samples.append(
                    {
                        "t_s": round(time.monotonic() - t0, 4),
                        "step": st.step_index,
                        "step_type": st.step_type,
                        "contact_estimate_N": s.contact.estimate_N,
                        "contact_true_N": s.sim.contact_true_N if s.sim is not None else None,
                        "ee_error_m": s.ee_error_m,
                        "stiffness_N_per_m": s.stiffness_N_per_m,
                        "stiffness_target_N_per_m": s.stiffness_target_N_per_m,
                        "folding_level": s.folding.level if s.folding else None,
                        "p_WB": list(s.p_WB),
                        "ee_W": list(s.ee_W) if s.ee_W is not None else None,
                    }
                )

    # --- the mission -------------------------------------------------------------------------

    async def _run(self, spec: MissionSpec, st: MissionStatus) -> None:
        st.state = "running"
        st.started_at = time.time()
        self._publish(st)
        self.store.save()  # on disk while it runs: a restart, however abrupt, reports it interrupted
        sampler = asyncio.get_running_loop().create_task(self._sampler(spec, st))
        try:
            for i, step in enumerate(spec.steps):
                st.step_index, st.step_type = i, step.type
                self._progress(st, 0.0)
                self._publish(st)
                self._say(st, f"step {i + 1}/{len(spec.steps)}: {step.type}")
                t_start = time.time()
                outcome, result = await self._step(spec, st, step)
                st.steps.append({"index": i, "type": step.type, "outcome": outcome, "result": result,
                                 "t_start": t_start, "t_end": time.time()})  # fmt: skip
                self._say(st, f"  {outcome}: {result}" if result else f"  {outcome}")
                self._warn(
                    f"mission {st.id} step {i + 1} {step.type}: {outcome}{': ' + result if result else ''}",
                    "info",
                )
            st.state, st.message = "done", "mission complete"
            st.progress = 1.0
            st.result = (
                "; ".join(s["result"] for s in st.steps if s["result"] and s["type"] == "push") or st.message
            )
            self._warn(f"mission {st.id} ({spec.name}) done: {st.result}"[:400], "info")
        except MissionInterrupted as exc:
            self._interrupted(st, str(exc))
        except MissionAbort as exc:
            st.state, st.message = "aborting", str(exc)
            self._publish(st)
            self._say(st, f"aborted: {exc}")
            self._warn(f"mission {st.id} aborted: {exc}")
            if "server stopping" not in str(exc):
                await self._safe_state(spec, st, exc.safe_action)
            st.state = "aborted"
            st.result = f"aborted at step {st.step_index + 1} ({st.step_type}): {exc}"
        except (CommandError, StepFailed) as exc:
            if self._server_stopping():  # refused because the shutdown landing began
                self._interrupted(st, f"the server is stopping ({exc})")
                return
            st.message = str(exc)
            self._say(st, f"failed: {exc}")
            self._warn(f"mission {st.id} failed at step {st.step_index + 1} ({st.step_type}): {exc}")
            await self._safe_state(spec, st, True)
            st.state = "failed"
            st.result = f"failed at step {st.step_index + 1} ({st.step_type}): {exc}"
        except asyncio.CancelledError:
            self._interrupted(st, "the server stopped (the web front is stopping)")
        except Exception as exc:  # a bug must end the mission visibly, never leave it "running"
            log.exception("mission %s failed", st.id)
            st.state, st.message = "failed", f"internal error: {type(exc).__name__}: {exc}"
            self._say(st, f"failed: {st.message}")
            self._warn(f"mission {st.id} failed: {st.message}")
        finally:
            sampler.cancel()
            self._own_land = False
            self._flown = False
            self._allow_level = None
            self._bias = 0.0
            st.ended_at = time.time()
            self._abort.pop(st.id, None)
            self._publish(None)
            if self._sid:  # the mission's principal ends: control goes back to its starter
                lk = self._base.link
                lk.send(
                    msgs.CloseSession(id=lk.next_id(), deadline=time.monotonic() + 5.0, session=self._sid)
                )
                self._sid = 0
            self.commands = self._base
            self.store.save_log(st)
            self.store.prune()
            self.store.save()

    def _server_stopping(self) -> bool:
        if self._stopping:
            return True
        try:
            return bool(self._snap().safety.state == "shutdown_landing")
        except Exception:  # noqa: BLE001 - no state: the core went away
            return True

    def _interrupted(self, st: MissionStatus, why: str) -> None:
        """End ``st`` interrupted (the failsafe lands; a restart reports it so)."""
        st.state, st.message = "interrupted", f"interrupted: {why}"
        st.result = f"interrupted at step {st.step_index + 1} ({st.step_type}): {why}"
        self._say(st, st.message)
        with contextlib.suppress(Exception):
            self._warn(f"mission {st.id} {st.message}")

    async def _safe_state(self, spec: MissionSpec, st: MissionStatus, act: bool) -> None:
        """End in the mission's safe state (unless a failsafe or the operator already acts)."""
        if not act:
            self._say(st, "no safe action of its own: the failsafe (or the operator) acts")
            return
        try:
            snap = self._snap()
            if snap.phase != "flying":
                await self.commands.set_arm_target(self.commands.home)
                return
            if spec.on_abort == "land":
                self._own_land = True
                await self.commands.land()
                self._say(st, "landing (on_abort: land)")
            else:
                await self._retract(RetractStep(type="retract"))
                self._say(st, "retracted")
        except Exception as r_exc:  # noqa: BLE001 - report, never raise from the task
            self._say(st, f"safe state not reached: {r_exc}")

    async def _retract(self, step: RetractStep) -> None:
        """Back off and centre the arm. The arm never extends while the body backs off (below
        mid-range, centring first would push the plate further into the surface, the compression
        that folds the ankle): it goes no higher than it is, then to mid-range once the body is back."""
        c = self.commands
        snap = self._snap()
        h = c.home
        if snap.phase != "flying":
            await c.set_arm_target(h)
            return
        await c.set_arm_target((h[0], h[1], min(h[2], snap.p_DE_ref[2])))
        yaw = math.radians(snap.yaw_ref_deg)
        b = snap.p_WB_target
        d = step.back_off_m
        goal = (b[0] - d * math.cos(yaw), b[1] - d * math.sin(yaw), b[2])
        await c.set_body_target(goal)
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end:  # backed off most of the way (or 10 s): clear of the surface
            s = self._snap()
            if s.phase != "flying" or math.dist(s.p_WB, goal) < 0.25 * d + 0.02:
                break
            await asyncio.sleep(0.05)
        if self._snap().phase == "flying":
            await c.set_arm_target(h)

    def _heading(self, snap: Any) -> tuple[float, float, float]:
        yaw = math.radians(snap.yaw_ref_deg)
        return (math.cos(yaw), math.sin(yaw), 0.0)

    async def _step(self, spec: MissionSpec, st: MissionStatus, step: Any) -> tuple[str, str]:
        """Run one step; returns (outcome, result): ok, skipped or stopped, and a sentence."""
        c = self.commands
        if isinstance(step, TakeoffStep):
            snap = self._snap()
            if snap.phase == "flying":
                return "skipped", f"already flying at {-snap.p_WB[2]:.2f} m"
            if not snap.armed:
                await c.arm()
            await c.takeoff(step.altitude_m)
            ok = await self._wait(spec, st, step.timeout_s, lambda s: s.phase == "flying"
                                  and abs(-s.p_WB[2] - step.altitude_m) < 0.05)  # fmt: skip
            if not ok:
                raise StepFailed(f"take-off did not reach {step.altitude_m:.2f} m in {step.timeout_s:.0f} s")
            return "ok", f"flying at {-self._snap().p_WB[2]:.2f} m"
        if isinstance(step, GotoStep):
            await c.set_body_target(step.p_WB_m)
            ok = await self._wait(
                spec, st, step.timeout_s, lambda s: math.dist(s.p_WB, step.p_WB_m) < step.tolerance_m
            )
            if not ok:
                raise StepFailed(f"goto did not reach {list(step.p_WB_m)} within {step.tolerance_m} m")
            return "ok", f"at {[round(x, 3) for x in self._snap().p_WB]}"
        if isinstance(step, EeMoveStep):
            return await self._ee_move(spec, st, step)
        if isinstance(step, SetPitchStep):
            await c.set_attitude(step.pitch_deg, None)
            await self._wait(spec, st, step.settle_s)
            return "ok", f"pitch {self._snap().euler_deg[1]:.1f} deg"
        if isinstance(step, SetArmStep):
            r = await (
                c.set_stiffness(step.k_N_per_m, keep="body")
                if step.k_N_per_m is not None
                else c.set_arm_height(step.height_mm, keep="body")
            )
            for w in r.warnings:
                self._say(st, f"  note: {w}")
            await self._wait(spec, st, step.settle_s)
            s = self._snap()
            return "ok", f"arm at {s.arm_height_mm:.1f} mm, {s.stiffness_target_N_per_m:.0f} N/m"
        if isinstance(step, ApproachStep):
            return await self._approach(spec, st, step)
        if isinstance(step, PushStep):
            if step.force_N is not None:
                return await self._push_force(spec, st, step)
            return await self._push_paper(spec, st, step)
        if isinstance(step, HoldStep):
            await self._wait(spec, st, step.duration_s)
            return "ok", ""
        if isinstance(step, RetractStep):
            await self._retract(step)
            await self._wait(spec, st, 1.0)
            return "ok", f"backed off {step.back_off_m:.2f} m, arm centred"
        if isinstance(step, LandStep):
            self._own_land = True
            await c.land()
            ok = await self._wait(spec, st, step.timeout_s, lambda s: s.landed and s.phase == "idle")
            if not ok:
                raise StepFailed("landing did not complete")
            return "ok", "landed and disarmed"
        raise StepFailed(f"unknown step {step!r}")

    async def _ee_move(self, spec: MissionSpec, st: MissionStatus, step: EeMoveStep) -> tuple[str, str]:
        c = self.commands
        snap = self._snap()
        if step.frame == "arm":
            r = await c.set_arm_target(step.p_m)
        else:
            base = snap.ee_ref_W if step.frame == "world_offset" else (0.0, 0.0, 0.0)
            target = tuple(b + p for b, p in zip(base, step.p_m, strict=True))
            r = await c.set_ee_target(target, step.mode)
        if r.applied.get("clamped"):
            raise StepFailed(f"the end-effector target is out of reach: {'; '.join(r.warnings)}")
        for w in r.warnings:
            self._say(st, f"  note: {w}")
        t_in = [0.0, time.monotonic()]

        def reached(s: Any) -> bool:
            now = time.monotonic()
            ok = s.ee_error_m is not None and s.ee_error_m < step.tolerance_m
            t_in[0] = t_in[0] + (now - t_in[1]) if ok else 0.0
            t_in[1] = now
            return t_in[0] >= step.settle_s

        if not await self._wait(spec, st, step.timeout_s, reached):
            e = self._snap().ee_error_m
            raise StepFailed(f"the end effector did not settle within {step.tolerance_m * 1e3:.0f} mm "
                             f"(error {e * 1e3 if e is not None else float('nan'):.1f} mm)")  # fmt: skip
        return "ok", f"end-effector error {self._snap().ee_error_m * 1e3:.1f} mm"

    def _force_gain(self, snap: Any) -> float:
        """The regulator's gain G (m/s of body reference per newton of force error), from the loop's
        known dynamics.

        The regulator's body targets carry ``force_hold``: in contact the flight core then holds the
        position integral's force along the arm's axis (pliant.control.pose), so the contact force
        answers the body reference as the pose loop's spring ``K_p,x`` in series with the arm's
        ``k_s``: ``F = K dx_ref``, ``K = K_p,x k_s / (K_p,x + k_s)`` (26 N/m at 30 and 200 N/m), after
        the fast poles of ``m s^2 + D_p,x s + K_p,x + k_s`` (omega_n about 11 rad/s, damping 0.28).
        (Without the hold the integral's slowest pole sits at ``-K_i / (K_p + k_s)``, -0.07 1/s: the
        force creeps after the reference for seconds and an integrating regulator on it overshoots;
        measured 1.84-1.90 N for 1.5 N.) The regulator integrates the force error, ``dx_ref/dt = G (F*
        - F)``, so the loop is first order, ``dF/dt = G K (F* - F)``: no overshoot, bandwidth ``a = G
        K``, and ``G = a / K`` with ``a`` = :attr:`FORCE_BANDWIDTH_1_S` (2 1/s), a fifth of omega_n:
        phase margin about 75 deg with 60 ms of delay (the check, the link, the estimate); the inner
        resonance (1 / (2 zeta) = 1.8 high) meets the loop at a / omega_n x 1.8 = 0.34, a gain margin
        of 3. Per check the reference moves ``G (F* - F) POLL_S`` whatever the wall time since the
        last one, so a runner stalled between two checks pauses the loop (the inner loop settles
        meanwhile; each check takes ``a POLL_S`` = 4 % of the error) instead of jumping. A wrong
        ``k_s`` only moves ``a`` (an arm at 80 or 290 N/m taken for 200: a = 1.7 or 2.1 1/s), never
        makes the loop overshoot. The speed bound ``MAX_PUSH_SPEED_M_S`` limits the force's rise to
        ``K`` times it (0.8 N/s)."""
        kp = self.commands.params.control.kp[0]
        k_s = max(1.0, float(snap.stiffness_N_per_m))
        return self.FORCE_BANDWIDTH_1_S * (kp + k_s) / (kp * k_s)

    async def _regulate(self, spec: MissionSpec, st: MissionStatus, target_N: float, start: tuple[float, ...],
                        offset: float, max_speed: float, max_offset: float) -> tuple[float, float]:  # fmt: skip
        """One regulation period: move the body reference along the heading by a speed
        proportional to the force error (:meth:`_force_gain`); returns (new offset, force: the mean
        of the last ``FORCE_MEAN_CHECKS`` estimates, the force the step judges too)."""
        snap = self._check(spec, st)
        r = self._recent
        r.append(snap.contact.estimate_N - self._bias)  # the free-air level measured before the contact
        del r[: -self.FORCE_MEAN_CHECKS]
        f = sum(r) / len(r)
        v = max(-max_speed, min(max_speed, self._force_gain(snap) * (target_N - f)))
        offset = max(-max_offset, min(max_offset, offset + v * self.POLL_S))
        d = self._heading(snap)
        await self.commands.set_body_target(
            tuple(start[i] + offset * d[i] for i in range(3)), force_hold=True
        )
        await asyncio.sleep(self.POLL_S)
        return offset, f

    async def _tare(self, spec: MissionSpec, st: MissionStatus, seconds: float = 0.6) -> tuple[float, float]:
        """The contact estimate's level and spread in free air (mean, peak above it), standing still."""
        vals = []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            vals.append(self._check(spec, st).contact.estimate_N)
            await asyncio.sleep(self.POLL_S)
        mean = sum(vals) / len(vals)
        return mean, max(vals) - mean

    async def _approach(self, spec: MissionSpec, st: MissionStatus, step: ApproachStep) -> tuple[str, str]:
        """Forward at ``speed_m_s`` until contact is certain (the estimate above its free-air noise
        for 60 ms), then regulate to ``contact_N``: the step ends when the force has stayed within
        ``margin_N`` of it for 0.5 s. Losing contact resumes the approach."""
        bias, spread = await self._tare(spec, st)
        self._bias = bias
        touch = max(0.5 * step.contact_N, 1.5 * spread)
        if touch >= step.contact_N - 0.5 * step.margin_N:
            raise StepFailed(f"the force estimate's noise ({spread:.2f} N) is too large to find a {step.contact_N} N "
                             "contact: raise contact_N")  # fmt: skip
        s0 = self._snap()
        start = tuple(s0.p_WB_target)
        t0 = time.monotonic()
        offset, peak, above = 0.0, 0.0, 0
        while True:
            while above < 3:  # phase 1: move until the force is above the noise for 3 polls in a row
                snap = self._check(spec, st)
                f = snap.contact.estimate_N - bias
                above = above + 1 if f >= touch else 0
                if offset >= step.max_distance_m:
                    raise StepFailed(f"no contact within {step.max_distance_m} m (force {f:.2f} N)")
                if time.monotonic() - t0 > step.timeout_s:
                    raise StepFailed(f"approach timed out after {offset:.2f} m")
                if above == 0:
                    offset += step.speed_m_s * self.POLL_S
                d = self._heading(snap)
                await self.commands.set_body_target(tuple(start[i] + offset * d[i] for i in range(3)))
                self._progress(st, offset / step.max_distance_m)
                await asyncio.sleep(self.POLL_S)
            touched_at = offset
            self._recent = []
            settled, lost, last = 0.0, 0.0, time.monotonic()
            while settled < 0.5 and lost < 0.5:  # phase 2: regulate to the contact force
                if time.monotonic() - t0 > step.timeout_s:
                    raise StepFailed(
                        f"the contact force did not settle at {step.contact_N} +- {step.margin_N} N"
                    )
                offset, f = await self._regulate(spec, st, step.contact_N, start, offset, self.MAX_PUSH_SPEED_M_S,
                                                 touched_at + 0.2)  # fmt: skip
                peak = max(peak, f)
                now = time.monotonic()
                settled = settled + (now - last) if abs(f - step.contact_N) <= step.margin_N else 0.0
                lost = lost + (now - last) if f < 0.5 * touch else 0.0
                last = now
            if settled >= 0.5:
                break
            self._say(st, f"  contact lost after {offset:.3f} m: approaching again")
            above = 0
        f = self._snap().contact.estimate_N - bias
        return "ok", (f"contact at {f:.2f} N (asked {step.contact_N} +- {step.margin_N} N; peak {peak:.2f} N) "
                      f"after {offset:.3f} m")  # fmt: skip

    async def _push_force(self, spec: MissionSpec, st: MissionStatus, step: PushStep) -> tuple[str, str]:
        """Push with the base until the contact force is ``force_N``, then hold it within
        ``tolerance_N`` for ``hold_s`` (continuously); the step ends there, with the statistics:
        the held force's mean, min and max, the hold's watched time (a stall between two checks is
        not counted) and the push's peak."""
        assert step.force_N is not None
        s0 = self._snap()
        start = tuple(s0.p_WB_target)
        t0 = time.monotonic()
        offset, held, last = 0.0, 0.0, time.monotonic()
        hold_t0 = last  # the wall clock at the hold's first watched instant
        self._recent = []
        during: list[float] = []
        peak = 0.0
        while held < step.hold_s:
            if time.monotonic() - t0 > step.timeout_s:
                raise StepFailed(f"could not hold {step.force_N} +- {step.tolerance_N} N for {step.hold_s:.1f} s "
                                 f"within {step.timeout_s:.0f} s (peak {peak:.2f} N)")  # fmt: skip
            offset, f = await self._regulate(
                spec, st, step.force_N, start, offset, self.MAX_PUSH_SPEED_M_S, 0.3
            )
            if f > step.max_force_N:
                raise MissionAbort(f"push force {f:.2f} N above the step's limit {step.max_force_N} N")
            peak = max(peak, f)
            now = time.monotonic()
            if abs(f - step.force_N) <= step.tolerance_N:
                # Only watched time counts: a runner stalled between two checks (a busy machine; the
                # front runs at normal priority) claims at most two periods of hold, not the stall.
                if not during:
                    hold_t0 = last
                held += min(now - last, 2 * self.POLL_S)
                during.append(f)
            else:
                held, during = 0.0, []
            last = now
            self._progress(st, held / step.hold_s if step.hold_s > 0 else 1.0)
        if not during:
            during = [self._snap().contact.estimate_N]
        mean = sum(during) / len(during)
        wall = time.monotonic() - hold_t0 if step.hold_s > 0 else 0.0
        return "ok", (f"held {mean:.2f} N (min {min(during):.2f}, max {max(during):.2f}) for {held:.1f} s "
                      f"watched ({wall:.1f} s of wall time, {len(during)} checks), asked {step.force_N} +- "
                      f"{step.tolerance_N} N; peak {peak:.2f} N")  # fmt: skip

    def _fold_level(self, snap: Any) -> str:
        """The folding level from the fold margins alone (knee and ankle). The monitor's ``level`` also
        rises to caution near a joint limit or the workspace boundary: a reason to be careful, not a
        sign that the arm is about to fold, so it does not end the paper's push (at 80 N/m the arm sits
        near its lowest height, a hip within a degree of its limit, before the push even starts)."""
        f = snap.folding
        if f is None:
            return "ok"
        fp = self.commands.params.folding
        m = min(f.knee_margin, f.ankle_margin)
        return "critical" if m < fp.critical_margin else "caution" if m < fp.caution_margin else "ok"

    async def _push_paper(self, spec: MissionSpec, st: MissionStatus, step: PushStep) -> tuple[str, str]:
        """The paper's pushes: raise the stiffness (ramp) and/or push further with the base, for
        ``duration_s``, or until the folding monitor reaches ``stop_at`` (a result: the arm stopped
        before it folded)."""
        c = self.commands
        s0 = self._snap()
        k0 = s0.stiffness_target_N_per_m
        start = tuple(s0.p_WB_target)
        t0 = time.monotonic()
        self._allow_level = "caution" if step.stop_at == "critical" else None  # the push may pass caution
        peak = 0.0
        # The push's clock: watched time, not wall time. A runner stalled between two checks advances
        # the stiffness ramp and the base by at most two periods, so that the folding monitor is read
        # at every step of the push instead of once after a jump.
        period = 0.05  # the push's checks, 20 Hz
        el, last = 0.0, t0
        while el < step.duration_s:
            now = time.monotonic()
            el += min(now - last, 2 * period)
            last = now
            snap = self._check(spec, st)
            f = snap.contact.estimate_N
            peak = max(peak, f)
            if f > step.max_force_N:
                raise MissionAbort(f"push force {f:.2f} N above the step's limit {step.max_force_N} N")
            lvl = self._fold_level(snap)
            if step.stop_at is not None and (
                lvl == step.stop_at or (step.stop_at == "caution" and lvl == "critical")
            ):
                self._allow_level = None
                return "stopped", (f"stopped before fold at {f:.2f} N, {snap.stiffness_N_per_m:.0f} N/m "
                                   f"({lvl}: {snap.folding.reason if snap.folding else ''})")  # fmt: skip
            if step.stiffness_to_N_per_m is not None:
                frac = min(el / step.ramp_s, 1.0)
                # the body stays: the arm extends into the wall (the paper's push raises the force so)
                await c.set_stiffness(k0 + (step.stiffness_to_N_per_m - k0) * frac, keep="body")
            if step.base_speed_m_s > 0:
                dd = step.base_speed_m_s * el
                d = self._heading(snap)
                await c.set_body_target(tuple(start[i] + dd * d[i] for i in range(3)))
            self._progress(st, el / step.duration_s)
            await asyncio.sleep(period)
        self._allow_level = None
        return "ok", f"pushed for {step.duration_s:.0f} s, peak {peak:.2f} N"


#: Missions a UI, the examples and the tests share (one definition each).
PRESETS: dict[str, dict[str, Any]] = {
    "push with rising stiffness (paper)": {
        "name": "push-stiff",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.3, "margin_N": 0.15, "max_distance_m": 1.5,
             "timeout_s": 60},
            {"type": "push", "stiffness_to_N_per_m": 290, "ramp_s": 20, "base_speed_m_s": 0.01, "duration_s": 30,
             "stop_at": "caution"},
            {"type": "retract"},
            {"type": "land"},
        ],
    },
    "push with the base, softest arm (paper)": {
        "name": "push-soft",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_arm", "k_N_per_m": 80, "settle_s": 1.0},
            {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.2, "margin_N": 0.1, "max_distance_m": 1.5,
             "timeout_s": 60},
            {"type": "push", "base_speed_m_s": 0.01, "duration_s": 40, "stop_at": "caution"},
            {"type": "retract"},
            {"type": "land"},
        ],
    },
    "inspection: push 1.5 N for 3 s": {
        "name": "inspection",
        "log_rate_hz": 20,
        "steps": [
            {"type": "takeoff", "altitude_m": 1.2},
            {"type": "set_pitch", "pitch_deg": 10, "settle_s": 3},
            {"type": "ee_move", "p_m": [0.0, 0.05, 0.0], "frame": "world_offset", "mode": "arm", "tolerance_m": 0.005},
            {"type": "set_arm", "k_N_per_m": 200, "settle_s": 1},
            {"type": "approach", "speed_m_s": 0.05, "contact_N": 0.3, "margin_N": 0.15, "max_distance_m": 1.5,
             "timeout_s": 60},
            {"type": "push", "force_N": 1.5, "hold_s": 3, "tolerance_N": 0.2, "timeout_s": 60},
            {"type": "retract"},
            {"type": "land"},
        ],
    },
    "hover at 15 deg pitch": {
        "name": "pitch",
        "steps": [
            {"type": "takeoff", "altitude_m": 1.0},
            {"type": "set_pitch", "pitch_deg": 15, "settle_s": 5},
            {"type": "set_pitch", "pitch_deg": 0, "settle_s": 3},
            {"type": "land"},
        ],
    },
}  # fmt: skip
