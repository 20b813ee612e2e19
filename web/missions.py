"""Scripted missions: a JSON document of steps, executed by the server with progress and abort.

Every step has limits (a timeout, and a force limit where it touches something). While a mission runs
the folding monitor is watched: a ``critical`` level (configurable: ``abort_on``) aborts the mission
into a retract (arm back to the middle of its range, body backed off the surface) before the arm folds.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from pliant.server import messages as msgs
from pliant.web.commands import CommandError, Commands

log = logging.getLogger("pliant.missions")

# Strict: numbers are numbers ("1" and true are refused), finite ones.
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class _Step(BaseModel):
    model_config = ConfigDict(extra="forbid")
    timeout_s: Finite = Field(60.0, gt=0, le=3600, description="the step fails after this long")


class TakeoffStep(_Step):
    type: Literal["takeoff"]
    altitude_m: Finite = Field(1.0, gt=0, le=20)


class GotoStep(_Step):
    type: Literal["goto"]
    p_WB: tuple[Finite, Finite, Finite] = Field(description="body position, NED, m")
    tolerance_m: Finite = Field(0.05, gt=0, le=5)


class SetPitchStep(_Step):
    type: Literal["set_pitch"]
    pitch_deg: Finite = Field(ge=-60, le=60)
    settle_s: Finite = Field(2.0, ge=0, le=60)


class SetArmStep(_Step):
    type: Literal["set_arm"]
    height_mm: Finite | None = Field(None, description="arm height along z_D, mm")
    k_N_per_m: Finite | None = Field(None, description="or a stiffness, N/m")
    settle_s: Finite = Field(1.0, ge=0, le=60)


class ApproachStep(_Step):
    type: Literal["approach"]
    speed_m_s: Finite = Field(0.05, gt=0, le=0.5, description="forward speed of the body reference")
    contact_N: Finite = Field(0.3, gt=0, le=10, description="contact when the arm load reaches this")
    max_distance_m: Finite = Field(1.0, gt=0, le=5)


class PushStep(_Step):
    type: Literal["push"]
    stiffness_to_N_per_m: Finite | None = Field(
        None, description="raise the stiffness to this (paper's push)"
    )
    ramp_s: Finite = Field(20.0, gt=0, le=600)
    base_speed_m_s: Finite = Field(0.0, ge=0, le=0.2, description="or push further with the base")
    duration_s: Finite = Field(20.0, gt=0, le=600)
    max_force_N: Finite = Field(6.0, gt=0, le=50, description="fail the step above this arm load")


class HoldStep(_Step):
    type: Literal["hold"]
    duration_s: Finite = Field(1.0, ge=0, le=600)


class RetractStep(_Step):
    type: Literal["retract"]
    back_off_m: Finite = Field(0.2, ge=0, le=2)


class LandStep(_Step):
    type: Literal["land"]


Step = Annotated[
    TakeoffStep
    | GotoStep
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
    name: str = Field("mission", max_length=100)
    steps: list[Step] = Field(min_length=1, max_length=200)
    abort_on: Literal["critical", "caution", "never"] = Field(
        "critical", description="folding level that aborts the mission into a retract"
    )


@dataclass
class MissionStatus:
    id: str
    name: str
    state: str = "pending"  # pending, running, done, aborted, failed
    step_index: int = -1
    step_type: str = ""
    progress: float = 0.0
    message: str = ""
    started_at: float | None = None
    ended_at: float | None = None
    log: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            k: getattr(self, k)
            for k in (
                "id",
                "name",
                "state",
                "step_index",
                "step_type",
                "progress",
                "message",
                "started_at",
                "ended_at",
                "log",
            )
        }


class MissionAbort(Exception):
    pass


class MissionRunner:
    """Runs at most one mission at a time, as an asyncio task on the server's event loop."""

    POLL_S = 0.02

    def __init__(self, commands: Commands) -> None:
        self.commands = commands
        self.missions: dict[str, MissionStatus] = {}
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._abort: dict[str, str] = {}
        self._ids = itertools.count(1)

    @property
    def active(self) -> MissionStatus | None:
        for m in self.missions.values():
            if m.state in ("pending", "running"):
                return m
        return None

    def start(self, spec: MissionSpec) -> MissionStatus:
        if self.active is not None:
            raise CommandError(f"mission {self.active.id} is running: abort it first", 409)
        mid = f"m{next(self._ids)}"
        st = MissionStatus(mid, spec.name)
        self.missions[mid] = st
        self._tasks[mid] = asyncio.get_running_loop().create_task(self._run(spec, st))
        return st

    def abort(self, mid: str, reason: str = "aborted by the operator") -> MissionStatus:
        st = self.missions.get(mid)
        if st is None:
            raise CommandError(f"no mission {mid}", 404)
        if st.state in ("pending", "running"):
            self._abort[mid] = reason
        return st

    async def stop(self) -> None:
        for mid in list(self._tasks):
            self._abort[mid] = "server stopping"
        for t in self._tasks.values():
            t.cancel()
        await asyncio.gather(*self._tasks.values(), return_exceptions=True)

    # --- execution ---------------------------------------------------------------------------

    async def _cmd(self, fn: Any, *args: Any) -> Any:
        return await fn(*args)

    def _snap(self) -> Any:
        return self.commands.link.snapshot()

    def _warn(self, text: str) -> None:
        self.commands.link.send(msgs.Notice(text=text))

    def _check(self, spec: MissionSpec, st: MissionStatus) -> None:
        reason = self._abort.get(st.id)
        if reason:
            raise MissionAbort(reason)
        snap = self._snap()
        safety = snap.safety.state
        if safety not in ("nominal", "teleop_hold") and spec.abort_on != "never":
            raise MissionAbort(f"safety {safety}: {snap.safety.reason}")
        f = snap.folding
        if f is not None and spec.abort_on != "never":
            lv = f.level
            if lv == "critical" or (spec.abort_on == "caution" and lv == "caution"):
                if "folding risk" in f.reason or f.level == "critical":
                    raise MissionAbort(f"folding {lv}: {f.reason}")

    async def _wait(
        self, spec: MissionSpec, st: MissionStatus, seconds: float, t0: float, total: float, until: Any = None
    ) -> bool:
        """Wait ``seconds`` (or until ``until()`` is true), checking aborts; True if ``until`` fired."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._check(spec, st)
            if until is not None and until():
                return True
            st.progress = min(1.0, (time.monotonic() - t0) / total) if total > 0 else 1.0
            await asyncio.sleep(self.POLL_S)
        return False

    async def _run(self, spec: MissionSpec, st: MissionStatus) -> None:
        st.state = "running"
        st.started_at = time.time()
        try:
            for i, step in enumerate(spec.steps):
                st.step_index, st.step_type, st.progress = i, step.type, 0.0
                st.log.append(f"step {i + 1}/{len(spec.steps)}: {step.type}")
                await self._step(spec, st, step)
            st.state, st.message = "done", "mission complete"
        except MissionAbort as exc:
            st.message = str(exc)
            st.log.append(f"aborted: {exc}")
            self._warn(f"mission {st.id} aborted: {exc}")
            if "server stopping" not in str(exc):
                try:  # the mission ends in its safe state before it says it has ended
                    await self._retract(RetractStep(type="retract"))
                    st.log.append("retracted")
                except Exception as r_exc:  # noqa: BLE001 - report, never raise from the task
                    st.log.append(f"retract failed: {r_exc}")
            st.state = "aborted"
        except CommandError as exc:
            st.state, st.message = "failed", str(exc)
            st.log.append(f"failed: {exc}")
            self._warn(f"mission {st.id} failed: {exc}")
        except asyncio.CancelledError:
            st.state, st.message = "aborted", "cancelled"
        except Exception as exc:  # a bug must end the mission visibly, never leave it "running"
            log.exception("mission %s failed", st.id)
            st.state, st.message = "failed", f"internal error: {type(exc).__name__}: {exc}"
            st.log.append(f"failed: {st.message}")
            self._warn(f"mission {st.id} failed: {st.message}")
        finally:
            st.ended_at = time.time()
            self._abort.pop(st.id, None)

    async def _retract(self, step: RetractStep) -> None:
        c = self.commands
        snap = self._snap()
        await self._cmd(c.set_arm_target, c.home)
        if snap.phase == "flying":
            yaw = math.radians(snap.yaw_ref_deg)
            b = snap.body_ref
            back = (b[0] - step.back_off_m * math.cos(yaw), b[1] - step.back_off_m * math.sin(yaw), b[2])
            await self._cmd(c.set_body_target, back)

    async def _step(self, spec: MissionSpec, st: MissionStatus, step: Any) -> None:
        c = self.commands
        t0 = time.monotonic()
        if isinstance(step, TakeoffStep):
            if not self._snap().armed:
                await self._cmd(c.arm)
            await self._cmd(c.takeoff, step.altitude_m)
            ok = await self._wait(
                spec, st, step.timeout_s, t0, step.timeout_s, lambda: self._snap().phase == "flying"
            )
            if not ok:
                raise CommandError(f"take-off did not complete in {step.timeout_s:.0f} s")
        elif isinstance(step, GotoStep):
            await self._cmd(c.set_body_target, step.p_WB)
            ok = await self._wait(
                spec,
                st,
                step.timeout_s,
                t0,
                step.timeout_s,
                lambda: math.dist(self._snap().p_WB, step.p_WB) < step.tolerance_m,
            )
            if not ok:
                raise CommandError(f"goto did not reach {list(step.p_WB)} within {step.tolerance_m} m")
        elif isinstance(step, SetPitchStep):
            await self._cmd(c.set_attitude, step.pitch_deg, None)
            await self._wait(spec, st, step.settle_s, t0, step.settle_s)
        elif isinstance(step, SetArmStep):
            if step.k_N_per_m is not None:
                await self._cmd(c.set_stiffness, step.k_N_per_m)
            elif step.height_mm is not None:
                await self._cmd(c.set_arm_height, step.height_mm)
            else:
                raise CommandError("set_arm needs height_mm or k_N_per_m")
            await self._wait(spec, st, step.settle_s, t0, step.settle_s)
        elif isinstance(step, ApproachStep):
            s0 = self._snap()
            yaw = math.radians(s0.yaw_ref_deg)
            start = s0.body_ref
            dist = 0.0
            while True:
                self._check(spec, st)
                f = self._snap().folding
                if f is not None and f.load_N >= step.contact_N:
                    st.log.append(f"contact at {f.load_N:.2f} N after {dist:.2f} m")
                    return
                if dist >= step.max_distance_m:
                    raise CommandError(f"no contact within {step.max_distance_m} m")
                if time.monotonic() - t0 > step.timeout_s:
                    raise CommandError("approach timed out")
                dist = min(step.max_distance_m, dist + step.speed_m_s * 0.1)
                p = (start[0] + dist * math.cos(yaw), start[1] + dist * math.sin(yaw), start[2])
                await self._cmd(c.set_body_target, p)
                st.progress = dist / step.max_distance_m
                await asyncio.sleep(0.1)
        elif isinstance(step, PushStep):
            s0 = self._snap()
            k0 = s0.stiffness_N_per_m or c.params.stiffness.k_range[0]
            yaw = math.radians(s0.yaw_ref_deg)
            start = s0.body_ref
            while (el := time.monotonic() - t0) < step.duration_s:
                self._check(spec, st)
                f = self._snap().folding
                if f is not None and f.load_N > step.max_force_N:
                    raise MissionAbort(
                        f"push force {f.load_N:.2f} N above the step's limit {step.max_force_N} N"
                    )
                if step.stiffness_to_N_per_m is not None:
                    frac = min(el / step.ramp_s, 1.0)
                    await self._cmd(c.set_stiffness, k0 + (step.stiffness_to_N_per_m - k0) * frac)
                if step.base_speed_m_s > 0:
                    d = step.base_speed_m_s * el
                    await self._cmd(
                        c.set_body_target,
                        (start[0] + d * math.cos(yaw), start[1] + d * math.sin(yaw), start[2]),
                    )
                st.progress = el / step.duration_s
                await asyncio.sleep(0.05)
        elif isinstance(step, HoldStep):
            await self._wait(spec, st, step.duration_s, t0, step.duration_s)
        elif isinstance(step, RetractStep):
            await self._retract(step)
            await self._wait(spec, st, 1.0, t0, 1.0)
        elif isinstance(step, LandStep):
            await self._cmd(c.land)
            ok = await self._wait(spec, st, step.timeout_s, t0, step.timeout_s, lambda: self._snap().landed)
            if not ok:
                raise CommandError("landing did not complete")
