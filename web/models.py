"""The typed answers of the HTTP API besides the snapshot: health, a command's outcome, a mission's
status and log, the parameters. ``msgspec`` structs, like the snapshot (pliant.server.messages): one
definition, which the routes encode, the OpenAPI schema publishes (every field with its description,
unit and frame) and the Python client (pliant.web.client) returns, with attribute access.
"""

from __future__ import annotations

from typing import Annotated, Any

import msgspec

from pliant.server.messages import Applied, MissionState, Refusal

__all__ = [
    "CommandOutcome",
    "ErrorOut",
    "FieldError",
    "Health",
    "MissionLogRow",
    "MissionStatus",
    "MissionStep",
    "Params",
    "SCHEMAS",
]


def _d(text: str) -> msgspec.Meta:
    return msgspec.Meta(description=text)


class Health(msgspec.Struct, frozen=True, kw_only=True):
    """``GET /api/health`` (no token needed): whether the server is alive, and which start of its
    flight core answers."""

    ok: Annotated[bool, _d("the flight core answers and its state is fresh (under 1 s old)")]
    backend: Annotated[str, _d("the backend flown: sim, sitl or hardware")]
    state_age_s: Annotated[float | None, _d("age of the latest snapshot, s (None: no state yet)")]
    teleop_port: Annotated[
        int, _d("the teleop gateway's port, where /ws/teleop is served first (0: none)")
    ] = 0
    boot_id: Annotated[
        str, _d("the flight core's start: changes when the server restarts (empty: no state yet)")
    ] = ""


class CommandOutcome(msgspec.Struct, frozen=True, kw_only=True):
    """A command the flight core applied (a refusal is an error status instead, with ``refusal``)."""

    ok: Annotated[bool, _d("applied")]
    message: Annotated[str, _d("what the core did, a sentence")] = ""
    warnings: Annotated[list[str], _d("what the operator should know (a clamp, a limit), sentences")] = []
    applied: Annotated[Applied, _d("the values the core applied")] = Applied()


class FieldError(msgspec.Struct, frozen=True, kw_only=True):
    """What is wrong with one field of a request."""

    loc: Annotated[list[str | int], _d("where: body, then the field's name (and an index in it)")]
    msg: Annotated[str, _d("what is wrong, a sentence")]
    type: Annotated[str | None, _d("the kind of error (missing, float_parsing, value_error, ...)")] = None


class ErrorOut(msgspec.Struct, frozen=True, kw_only=True):
    """Every refusal's answer (any status from 401 to 503)."""

    detail: Annotated[str, _d("why, a sentence a person can act on")]
    errors: Annotated[list[FieldError] | None, _d("422: one per invalid field")] = None
    refusal: Annotated[
        Refusal | None,
        _d("the flight core's reason as data: its kind, the protection in force, who caused it"),
    ] = None


class MissionStep(msgspec.Struct, frozen=True, kw_only=True):
    """One step of a mission, once it ended."""

    index: Annotated[int, _d("the step's index in the document, from 0")]
    type: Annotated[str, _d("the step's type (takeoff, goto, approach, push, hold, ...)")]
    outcome: Annotated[str, _d("done, or how it ended (failed, aborted, stopped at a level, ...)")]
    result: Annotated[str, _d("what it measured or why it failed, a sentence")] = ""
    t_start: Annotated[float, _d("when it started, wall time, s since the Unix epoch")]
    t_end: Annotated[float, _d("when it ended, wall time, s since the Unix epoch")]


class MissionStatus(msgspec.Struct, frozen=True, kw_only=True):
    """A mission's status (``GET /api/missions/{id}``); kept in the state directory across restarts."""

    id: Annotated[str, _d("the mission's id (never reused)")]
    name: Annotated[str, _d("its name, from its document")]
    state: Annotated[MissionState, _d("interrupted: the server restarted while it ran")]
    step_index: Annotated[int, _d("the running (or last) step, from 0 (-1: none yet)")] = -1
    step_type: Annotated[str, _d("that step's type")] = ""
    step_progress: Annotated[float, _d("of the running step, a fraction in [0, 1]")] = 0.0
    progress: Annotated[float, _d("of the whole mission, a fraction in [0, 1] (1 when done)")] = 0.0
    message: Annotated[str, _d("what it is doing, a sentence")] = ""
    result: Annotated[str, _d("how it ended, a sentence (empty while it runs)")] = ""
    started_at: Annotated[float | None, _d("when it started, wall time, s since the Unix epoch")] = None
    ended_at: Annotated[float | None, _d("when it ended, wall time, s since the Unix epoch")] = None
    log: Annotated[list[str], _d("its journal, one line per event, oldest first")] = []
    steps: Annotated[list[MissionStep], _d("the steps that ended, in order")] = []
    n_steps: Annotated[int, _d("steps in its document")] = 0
    spec: Annotated[dict[str, Any], _d("its document, as started (see MissionSpec)")] = {}
    samples: Annotated[int, _d("rows in its log (GET /api/missions/{id}/log)")] = 0


class MissionLogRow(msgspec.Struct, frozen=True, kw_only=True):
    """One sample of a mission's log (taken at its ``log_rate_hz``)."""

    t_s: Annotated[float, _d("time since the mission started, s (CLOCK_MONOTONIC)")]
    step: Annotated[int, _d("the step running, from 0")]
    step_type: Annotated[str, _d("its type")]
    contact_estimate_N: Annotated[
        float, _d("the robot's contact force estimate, N (Snapshot.contact.estimate_N)")
    ]
    contact_true_N: Annotated[
        float | None, _d("the simulator's true contact force, N (None: not the simulator)")
    ]
    ee_error_m: Annotated[float | None, _d("end-effector distance from its reference, m")]
    stiffness_N_per_m: Annotated[float | None, _d("the arm's physical stiffness, N/m")]
    stiffness_target_N_per_m: Annotated[float, _d("the commanded height's stiffness, N/m")]
    folding_level: Annotated[str | None, _d("the folding monitor's level: ok, caution, critical")]
    p_WB: Annotated[list[float], _d("body position, W (NED), m")]
    ee_W: Annotated[list[float] | None, _d("end-effector position, W (NED), m")]


class Params(msgspec.Struct, frozen=True, kw_only=True):
    """The robot parameters the server runs with (``GET /api/params``): each section is the
    parameter file's (pliant.control.params), SI units unless a name's suffix says otherwise."""

    vehicle: Annotated[dict[str, Any], _d("the vehicle: mass (kg), inertia (kg m^2), rotor geometry (m)")]
    delta: Annotated[dict[str, Any], _d("the delta arm's geometry (m) and joint limits (rad)")]
    stiffness: Annotated[dict[str, Any], _d("the stiffness map over the arm height (N/m)")]
    folding: Annotated[dict[str, Any], _d("the folding monitor's margins (fractions) and thresholds")]
    battery: Annotated[dict[str, Any], _d("the battery model (V, Wh, W)")]
    control: Annotated[dict[str, Any], _d("the controller's gains and limits")]
    arm_servo: Annotated[dict[str, Any], _d("the arm servos' model (ticks, A, rad/s)")]
    mount: Annotated[dict[str, Any], _d("where the arm is mounted: p_BD_m (B, m) and R_BD (D to B)")]
    sources: Annotated[dict[str, Any], _d("where each value comes from: the paper, or a named assumption")]


#: the structs whose schemas the OpenAPI document publishes (pliant.web.app.openapi_with_snapshot)
SCHEMAS: tuple[type[msgspec.Struct], ...] = (
    Health,
    CommandOutcome,
    MissionStatus,
    MissionLogRow,
    Params,
    Refusal,
    ErrorOut,
)
