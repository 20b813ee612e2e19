"""The messages between the flight core and the web front: small typed records, never closures.

The two processes share nothing but these (STYLE.md, "Processes"). Every message is a frozen
``msgspec.Struct``; on the channel it is MessagePack with a ``kind`` tag, so a reader (and a tool) can
follow a stiffness value from the route that built a :class:`Stiffness` to the tick that applies it.

Front to core:

* **targets** (:class:`ArmTarget`, :class:`ArmHeight`, :class:`Stiffness`, :class:`EeTarget`,
  :class:`BodyTarget`, :class:`Pitch`, :class:`Yaw`, :class:`TeleopBeat`) go into latest-wins slots:
  a backlog can never replay stale targets; an overwritten one is answered ``superseded``;
* **discrete commands** (:class:`ArmMotors`, :class:`Takeoff`, :class:`Land`, ...) go through a
  bounded queue;
* every command carries an ``id``, a ``deadline`` (CLOCK_MONOTONIC, s) after which it is never
  applied, and gets exactly one :class:`Outcome`;
* :class:`Kill` is handled the moment it is read, ahead of everything else;
* :class:`Beat` is the front's heartbeat: a silent channel is an operator-link loss.

Core to front: :class:`Welcome` (once), :class:`Outcome`, :class:`SnapshotMsg` (every tick).

Times called ``received``/``deadline``/``mono`` are ``time.monotonic()`` values: CLOCK_MONOTONIC is
one clock for every process on the machine.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

V3 = tuple[float, float, float]
Q4 = tuple[float, float, float, float]


class Message(msgspec.Struct, frozen=True, tag=True, tag_field="kind", kw_only=True):
    """Base of every channel message (tagged with its class name)."""


# --- front -> core ----------------------------------------------------------------------------


class Hello(Message, frozen=True, kw_only=True):
    """The front's first message: who it is."""

    pid: int
    version: str


class Ready(Message, frozen=True, kw_only=True):
    """The front serves: its HTTP server accepts connections. ``priority``: what scheduling it got."""

    pid: int
    priority: str = ""


class Beat(Message, frozen=True, kw_only=True):
    """The front's heartbeat, sent from its event loop: it proves the front is responsive."""

    t: float


class Notice(Message, frozen=True, kw_only=True):
    """A line from the front for the journal, the alerts and the flight record (missions), with the
    alert's ``severity`` (info for a routine step, warning for an abort)."""

    text: str
    severity: Literal["info", "warning", "critical"] = "warning"


class PageNote(msgspec.Struct, frozen=True, kw_only=True):
    """A notice for an operator's page: ``severity`` (info, warning, critical), where it comes from
    (``source``: "3D view", ...), and the ``text`` a person reads."""

    severity: Literal["info", "warning", "critical"] = "warning"
    source: str = ""
    text: str


class PageNotice(Message, frozen=True, kw_only=True):
    """Something to tell the page of operator session ``session`` (a refusal the 3D view's proxy
    made): front -> core -> the peer whose socket carries that session (it may be another process),
    which sends it as ``{"notice": note}`` on that socket."""

    session: int
    note: PageNote


class MissionUpdate(Message, frozen=True, kw_only=True):
    """The running mission as the front's mission runner sees it (latest wins; recorded on change)."""

    mission: MissionView | None


class Command(Message, frozen=True, kw_only=True):
    """Base of every command. ``session``: its principal, an open session of the core (a console
    page, a teleop socket, the web process's script principal for HTTP, a mission; 0 is refused, but
    for a :class:`Kill`). ``stream``: a frame of a teleop stream (it feeds the holder's deadman and
    waits for a resume after a protection). ``received``: CLOCK_MONOTONIC when it entered the web
    process (the deadman's clock; a stream frame older than the deadman time is never applied).
    ``origin``: the path it came by (http, console, ui, teleop, mission), for the record."""

    id: int
    deadline: float
    session: int = 0
    stream: bool = False
    received: float = 0.0
    origin: str = ""


class Target(Command, frozen=True, kw_only=True):
    """A continuous target: latest wins in its slot (:attr:`slot`)."""

    @property
    def slot(self) -> str:
        return "arm"


class ArmTarget(Target, frozen=True, kw_only=True):
    """Arm reference in D (m); clamped into the workspace with a warning when unreachable, or
    refused (422) with ``clamp`` false."""

    p_DE: V3
    clamp: bool = True


class ArmHeight(Target, frozen=True, kw_only=True):
    """Arm height along z_D (mm); the lateral offset is kept. ``keep``: in flight, what stays where
    it is: "ee" the end effector (the body moves by the arm's change), "body" the body (the end
    effector moves along the arm: a mission's push that raises the stiffness against a wall)."""

    height_mm: float
    keep: Literal["ee", "body"] = "ee"


class Stiffness(Target, frozen=True, kw_only=True):
    """Arm stiffness (N/m): the arm moves to the height with that stiffness; the lateral offset is
    kept; ``keep`` as :class:`ArmHeight`'s."""

    k_N_per_m: float
    keep: Literal["ee", "body"] = "ee"


class EeTarget(Target, frozen=True, kw_only=True):
    """End-effector target in W (m); ``mode`` arm, body or auto (arm when it reaches, else body)."""

    p_WE: V3
    mode: Literal["auto", "arm", "body"] = "auto"
    clamp: bool = True

    @property
    def slot(self) -> str:
        return "ee"


class BodyTarget(Target, frozen=True, kw_only=True):
    """Body position target, NED (m). ``force_hold``: the target is a force regulator's (a mission's
    contact step): in contact the position integral holds its force along the arm's axis."""

    p_WB: V3
    force_hold: bool = False

    @property
    def slot(self) -> str:
        return "body"


class Pitch(Target, frozen=True, kw_only=True):
    pitch_deg: float

    @property
    def slot(self) -> str:
        return "pitch"


class Yaw(Target, frozen=True, kw_only=True):
    yaw_deg: float

    @property
    def slot(self) -> str:
        return "yaw"


class TeleopBeat(Target, frozen=True, kw_only=True):
    """A teleop heartbeat: no target, only the deadman (a session's latest wins)."""

    @property
    def slot(self) -> str:
        return f"beat:{self.session}"


class ArmMotors(Command, frozen=True, kw_only=True):
    """Arm the motors (on the ground)."""


class DisarmMotors(Command, frozen=True, kw_only=True):
    """Disarm the motors (on the ground)."""


class Takeoff(Command, frozen=True, kw_only=True):
    altitude_m: float = 1.0


class Land(Command, frozen=True, kw_only=True):
    pass


class ArmTorque(Command, frozen=True, kw_only=True):
    """Arm servo torque on or off."""

    enabled: bool


class Compensation(Command, frozen=True, kw_only=True):
    """Whether the arm compensates body motion."""

    enabled: bool


class ResetLoopStats(Command, frozen=True, kw_only=True):
    """Start the loop's statistics (jitter, cost, rate) afresh: for benchmarks and diagnostics."""


class ResetKill(Command, frozen=True, kw_only=True):
    """After a kill, once landed and disarmed: allow arming again."""


class OpenSession(Command, frozen=True, kw_only=True):
    """A new principal (pliant.server.sessions): ``role`` console, teleop, script, mission or viewer.
    An interactive one (console, teleop) takes control when nobody holds it. A mission is opened on
    behalf of ``session`` (the principal that starts it, which must hold control or find it free,
    with no protection in force) and takes control from it until it ends. ``key``: also issue a
    session key (``applied["key"]``), by which other connections, in any web process, join this
    session (:class:`ResolveKey`); it ends with the session."""

    label: str
    role: Literal["console", "teleop", "script", "mission", "viewer"] = "teleop"
    key: bool = False


class Resume(Command, frozen=True, kw_only=True):
    """An explicit operator action: the session's stream may act again after a protection, and its
    teleop hold ends (pliant.server.sessions)."""


class ReleaseControl(Command, frozen=True, kw_only=True):
    """The session gives control up (nobody holds it then)."""


class AckAlert(Command, frozen=True, kw_only=True):
    """Acknowledge latched critical alert ``seq`` (0: every one)."""

    seq: int = 0


class ResolveKey(Command, frozen=True, kw_only=True):
    """Which open session a key belongs to: ``applied["session"]`` (0: none, or it has ended)."""

    key: str


class CloseSession(Command, frozen=True, kw_only=True):
    """The session's connection ended; ``release``: cleanly (the client closed it), which releases
    control, where a lost connection of a teleoperating holder trips its deadman."""

    release: bool = False


class TakeControl(Command, frozen=True, kw_only=True):
    """The session takes control from whoever holds it."""


class Kill(Command, frozen=True, kw_only=True):
    """Motors off now. Handled the moment the core reads it; latched until :class:`ResetKill`.
    Never refused: not for its principal either (``key``: the session key it came with, if any,
    resolved by the core itself for the record: who killed)."""

    reason: str = "operator"
    key: str = ""


FrontMessage = (
    Hello
    | Ready
    | Beat
    | Notice
    | MissionUpdate
    | ArmTarget
    | ArmHeight
    | Stiffness
    | EeTarget
    | BodyTarget
    | Pitch
    | Yaw
    | TeleopBeat
    | ArmMotors
    | DisarmMotors
    | Takeoff
    | Land
    | ArmTorque
    | Compensation
    | ResetKill
    | ResetLoopStats
    | OpenSession
    | CloseSession
    | TakeControl
    | ReleaseControl
    | Resume
    | AckAlert
    | ResolveKey
    | PageNotice
    | Kill
)

DISCRETE = (
    ArmMotors,
    DisarmMotors,
    Takeoff,
    Land,
    ArmTorque,
    Compensation,
    ResetKill,
    ResetLoopStats,
    AckAlert,
)
#: handled by the core's channel reader the moment it reads them (in order with the frames after)
SESSION_OPS = (OpenSession, CloseSession, TakeControl, ReleaseControl, Resume, ResolveKey)


# --- core -> front ----------------------------------------------------------------------------


class Welcome(Message, frozen=True, kw_only=True):
    """The core's answer to :class:`Hello`: what the front needs to serve (settings as JSON, the
    tokens, the parameter file) and the core's identity."""

    settings_json: str
    operator_token: str
    viewer_token: str
    core_pid: int
    started_wall: float
    priority: str
    #: this peer's command ids start above it (each web process has its own range, so the core
    #: routes every outcome back to the process that sent the command)
    id_base: int = 0
    #: the teleop gateway's port (0: none; ``/ws/teleop`` is then served by the front only)
    teleop_port: int = 0
    #: the front's port (the teleop gateway accepts the console page's Origin from it)
    front_port: int = 0


class Refusal(msgspec.Struct, frozen=True, kw_only=True):
    """Why a command was refused, as data (the contract: docs/safety.md)."""

    kind: Annotated[
        Literal["principal", "control", "protection", "resume", "stale", "state", "invalid"],
        msgspec.Meta(
            description="principal: no such session, or a viewer; control: another principal holds control"
            " (by, by_label); protection: a safety state, a landing or the kill is in force (name); resume:"
            " the stream must resume after protection name; stale: a stream frame older than the deadman"
            " time; state: the phase or the vehicle does not allow it; invalid: the values (name: the field)"
        ),
    ]
    name: Annotated[
        str,
        msgspec.Meta(description="the protection in force (a safety state, landing, killed), or the field"),
    ] = ""
    by: Annotated[
        int,
        msgspec.Meta(
            description="session id of the principal that caused it (holds control, landed, killed)"
        ),
    ] = 0
    by_label: Annotated[str, msgspec.Meta(description="that principal's label: who")] = ""


def _a(text: str) -> msgspec.Meta:
    return msgspec.Meta(description=text)


class Applied(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True):
    """What a command changed, as the core applied it (every field optional: a command sets those
    it changed)."""

    p_DE: Annotated[tuple[float, float, float] | None, _a("the arm target applied, D, m")] = None
    clamped: Annotated[bool | None, _a("the target was clamped into the workspace")] = None
    clamped_by_mm: Annotated[float | None, _a("by how much it was clamped, mm")] = None
    stiffness_N_per_m: Annotated[float | None, _a("the stiffness of the applied arm height, N/m")] = None
    height_mm: Annotated[float | None, _a("the applied arm height along z_D, mm")] = None
    k_N_per_m: Annotated[float | None, _a("the applied stiffness, N/m")] = None
    moved: Annotated[Literal["arm", "body"] | None, _a("what an end-effector target moved")] = None
    ee_moved_mm: Annotated[
        float | None,
        _a(
            "how far an arm-height or stiffness change moves the end effector, mm (0: the body moved instead)"
        ),
    ] = None
    body_moved_mm: Annotated[
        float | None, _a("how far the body's target moved to keep the end effector where it was, mm")
    ] = None
    p_WB: Annotated[tuple[float, float, float] | None, _a("the body target applied, W (NED), m")] = None
    pitch_deg: Annotated[float | None, _a("the pitch reference applied, deg")] = None
    yaw_deg: Annotated[float | None, _a("the yaw reference applied, deg")] = None
    torque: Annotated[bool | None, _a("the arm servo torque set")] = None
    compensate: Annotated[bool | None, _a("the body-motion compensation set")] = None
    altitude_m: Annotated[float | None, _a("the take-off altitude, m")] = None
    by: Annotated[str | None, _a("a landing's or a kill's principal: who")] = None
    session: Annotated[int | None, _a("a session id (a new session's, or the one a key resolves to)")] = None
    holder: Annotated[int | None, _a("the control holder's session id after the command")] = None
    key: Annotated[str | None, _a("a new session's key")] = None
    acknowledged: Annotated[int | None, _a("how many alerts were acknowledged")] = None

    def as_dict(self) -> dict[str, Any]:
        """The fields it has (what the HTTP answer's ``applied`` shows)."""
        return {k: v for k, v in msgspec.structs.asdict(self).items() if v is not None}


class Outcome(Message, frozen=True, kw_only=True):
    """What became of command ``id``. ``status``: 200 applied, 409 refused in this state, 422 invalid,
    503 a device did not answer or the deadline passed (then it was *not* applied). ``superseded``: a
    newer target took its slot before a tick applied it. ``t_applied``: CLOCK_MONOTONIC when the tick
    that used it sent the commands (0 when not applied)."""

    id: int
    ok: bool
    status: int = 200
    message: str = ""
    warnings: tuple[str, ...] = ()
    applied: Applied = Applied()
    superseded: bool = False
    t_applied: float = 0.0
    refusal: Refusal | None = None


# --- the snapshot -----------------------------------------------------------------------------
#
# Every field says its unit, frame and meaning (``Annotated[..., Meta(description=...)]``): the one
# definition, read by the Python client's type checker and published in the OpenAPI schema
# (tests/unit/test_schema_docs.py fails on a field without one).

#: the vehicle's phase (pliant.server.controller.Phase)
PhaseName = Literal["idle", "takeoff", "flying", "landing", "killed"]
#: the safety state (pliant.server.safety.SafetyState; the contract table: docs/safety.md)
SafetyStateName = Literal[
    "nominal",
    "teleop_hold",
    "fold_retract",
    "operator_hold",
    "arm_retract",
    "arm_torque_off",
    "link_hold",
    "shutdown_landing",
    "battery_landing",
    "operator_landing",
    "link_landing",
    "killed",
]
#: a folding level (pliant.control.folding)
FoldLevel = Literal["ok", "caution", "critical"]
#: an alert's or a state's severity
Severity = Literal["info", "warning", "critical"]
#: a mission's state (pliant.web.missions): ``interrupted`` when a restart ended it
MissionState = Literal["pending", "running", "aborting", "done", "aborted", "failed", "interrupted"]
#: the battery's level (pliant.server.alerts)
BatteryLevel = Literal["ok", "warning", "critical"]
#: a link's health (pliant.hardware.backend.LinkStatus)
LinkState = Literal["ok", "degraded", "lost"]


def _d(text: str) -> msgspec.Meta:
    return msgspec.Meta(description=text)


class View(msgspec.Struct, frozen=True, kw_only=True):
    """Base of the snapshot's parts (untagged: nested in the snapshot)."""


class FoldingView(View, frozen=True, kw_only=True):
    """The critical-folding monitor's output at this tick (pliant.control.folding). The level every
    screen shows (debounced workspace cautions) is ``Snapshot.alerts.folding``."""

    level: Annotated[FoldLevel, _d("the monitor's level: joint-limit and workspace cautions included")]
    knee_margin: Annotated[float, _d("knee fold margin, a fraction: 1 unloaded, 0 at the fold")]
    ankle_margin: Annotated[float, _d("ankle fold margin, a fraction: 1 unloaded, 0 at the fold")]
    knee_level: Annotated[FoldLevel, _d("the knee margin's level alone")] = "ok"
    ankle_level: Annotated[FoldLevel, _d("the ankle margin's level alone")] = "ok"
    mode: Annotated[Literal["knee", "ankle"], _d("the fold nearer to happening")]
    load_N: Annotated[
        float, _d("the fold-relevant contact load, N (axial push plus a weighted lateral part)")
    ]
    knee_force_N: Annotated[float, _d("the load at which the knee folds at this configuration, N")]
    ankle_force_N: Annotated[float, _d("the load at which the ankle folds at this configuration, N")]
    compression_to_fold_mm: Annotated[float, _d("further compression of the arm until the nearer fold, mm")]
    reason: Annotated[str, _d("a sentence for the operator (empty when ok)")]
    unmeasured: Annotated[
        bool,
        _d(
            "the identified fold law is extrapolated here: outside the fold tests' heights or load directions"
        ),
    ] = False


class ActuatorsView(View, frozen=True, kw_only=True):
    """The allocation's output this tick (pliant.control.allocation): rotor thrusts and tilts."""

    T12_N: Annotated[float, _d("thrust of the front rotor pair (rotors 1 and 2), N")]
    T34_N: Annotated[float, _d("thrust of the rear rotor pair (rotors 3 and 4), N")]
    T5_N: Annotated[float, _d("thrust of the tail rotor (rotor 5), N")]
    alpha0_deg: Annotated[float, _d("tilt of the first tiltrotor, deg")]
    alpha1_deg: Annotated[float, _d("tilt of the second tiltrotor, deg")]
    omega_rad_s: Annotated[tuple[float, ...], _d("rotor speeds, rad/s, one per rotor")]
    saturated: Annotated[bool, _d("an actuator limit cut the demanded wrench")]
    limited: Annotated[tuple[str, ...], _d("the allocation stages that were cut (empty: none)")]
    sent: Annotated[bool, _d("the commands went to the flight controller this tick")]


class BatteryView(View, frozen=True, kw_only=True):
    """The flight battery."""

    voltage_V: Annotated[float, _d("pack voltage, V")]
    remaining: Annotated[float, _d("charge remaining, a fraction in [0, 1]")]
    flight_time_remaining_s: Annotated[float, _d("estimated hover time left at this charge, s")]


class ServoView(View, frozen=True, kw_only=True):
    """One arm servo (hip 1, 2, 3 in order)."""

    ok: Annotated[bool, _d("the servo answers with no fault")]
    fault: Annotated[str, _d("its fault (overload, overheat, missing, ...); empty when none")]
    temperature_C: Annotated[float, _d("its temperature, degrees Celsius")]


class LoopStats(View, frozen=True, kw_only=True):
    """The fixed-rate control loop's statistics since start (or the last reset)."""

    rate_hz: Annotated[float, _d("measured tick rate, Hz")]
    ticks: Annotated[int, _d("ticks run")]
    period_mean_ms: Annotated[float, _d("mean tick period, ms")]
    jitter_p50_ms: Annotated[float, _d("median deviation of a tick's start from its schedule, ms")]
    jitter_p99_ms: Annotated[float, _d("99th percentile of that deviation, ms")]
    jitter_max_ms: Annotated[float, _d("largest deviation, ms")]
    overruns: Annotated[int, _d("ticks that ran past their period")]
    tick_cost_p50_ms: Annotated[float, _d("median compute time of one tick, ms")]
    priority: Annotated[str, _d("the scheduling the flight core got (real-time or normal)")] = ""


class TeleopView(View, frozen=True, kw_only=True):
    """The deadman of the control holder's teleop session."""

    active: Annotated[bool, _d("the holder has sent a teleop message")]
    deadman_tripped: Annotated[bool, _d("the holder's deadman tripped: the teleop hold is on")]
    session: Annotated[int, _d("the holder's session id (0: none)")] = 0
    age_s: Annotated[float | None, _d("time since its last teleop message was received, s")] = None


class SafetyView(View, frozen=True, kw_only=True):
    """The safety state (pliant.server.safety; the contract: docs/safety.md): what every screen shows."""

    state: Annotated[SafetyStateName, _d("the safety state in force")]
    reason: Annotated[str, _d("why it was entered, a sentence")]
    severity: Annotated[Severity, _d("how the core rates it")] = "info"


class ArmRefChangeView(View, frozen=True, kw_only=True):
    """What changed the arm's reference last, as the core saw it (its height sets the stiffness: a
    screen names a stiffness change's cause from this, not from a guess)."""

    seq: Annotated[int, _d("counts the changes of the arm's reference since the core started")] = 0
    by: Annotated[
        Literal["start", "command", "safety", "landing"],
        _d("the kind of cause: a command, a safety protection (a fold retract), a landing's reset"),
    ] = "start"
    origin: Annotated[str, _d("the command's path (teleop, console, http, ui, mission; empty otherwise)")] = (
        ""
    )
    text: Annotated[str, _d("the cause, a sentence")] = ""


class ControlView(View, frozen=True, kw_only=True):
    """The operator lock (pliant.server.sessions): who holds control, who moved the robot last."""

    holder: Annotated[int, _d("session id of the control holder (0: nobody)")]
    label: Annotated[str, _d("the holder's label (console, teleop, a mission's name, ...)")]
    since: Annotated[float | None, _d("when the holder took control, wall time, s since the Unix epoch")]
    sessions: Annotated[int, _d("open sessions (principals)")]
    kind: Annotated[str, _d("the holder's role: console, teleop, script or mission (empty: nobody)")] = ""
    last_by: Annotated[int, _d("session id of the principal whose command the core applied last")] = 0
    last_by_label: Annotated[str, _d("that principal's label: who moved the robot last")] = ""


class ContactView(View, frozen=True, kw_only=True):
    """The contact force on the end effector as the robot knows it (the folding monitor's ``load_N``
    adds a weighted lateral part, see pliant.control.folding)."""

    estimate_N: Annotated[
        float, _d("the push along the arm's axis, -f_z in D, N (>= 0): what a mission regulates")
    ]
    estimate_D: Annotated[V3, _d("the whole estimated contact force, in D, N")]
    source: Annotated[
        str, _d("where the estimate comes from (the arm servos' currents through its statics)")
    ] = "servo currents"


class MissionView(View, frozen=True, kw_only=True):
    """The mission the web front runs (None when none runs)."""

    id: Annotated[str, _d("the mission's id")]
    name: Annotated[str, _d("its name (from its document)")]
    state: Annotated[MissionState, _d("its state")]
    step_index: Annotated[int, _d("the running step, from 0 (-1: none yet)")]
    step_type: Annotated[str, _d("the running step's type (takeoff, goto, push, ...)")]
    progress: Annotated[float, _d("of the whole mission, a fraction in [0, 1]")]
    message: Annotated[str, _d("what it is doing, a sentence")]


class SurfaceView(View, frozen=True, kw_only=True):
    """A plane in the simulated world (the wall)."""

    point_W: Annotated[V3, _d("a point of the plane, W (NED), m")]
    normal_W: Annotated[V3, _d("its unit normal, W (NED), pointing out of the wall towards the robot")]


class SimView(View, frozen=True, kw_only=True):
    """The simulator's truth (only when the simulator flies the vehicle): what no real robot knows."""

    p_WB_true: Annotated[V3, _d("true body position, W (NED), m")]
    ee_W_true: Annotated[V3, _d("true end-effector position, W (NED), m")]
    contact_true_N: Annotated[float, _d("true normal contact force on the wall, N")]
    ft_sensor_N: Annotated[float, _d("what a force/torque sensor on the wall reads (with its noise), N")]
    folded: Annotated[str, _d("the fold the simulated arm is in (knee or ankle); empty when not folded")]
    surface: Annotated[SurfaceView | None, _d("the simulated wall (None: no wall)")]


class DevicesView(View, frozen=True, kw_only=True):
    """The drivers' status (refreshed at 2 Hz)."""

    flight: Annotated[str, _d("the flight backend's driver")]
    arm: Annotated[str, _d("the arm backend's driver")]
    flight_mode: Annotated[str, _d("the flight controller's mode, as it reports it")] = ""
    flight_events: Annotated[tuple[str, ...], _d("the flight driver's latest events, oldest first")] = ()
    flight_counters: Annotated[dict[str, int], _d("the flight link's message counters, by name")] = {}
    arm_errors: Annotated[tuple[str, ...], _d("the arm driver's latest errors, oldest first")] = ()
    arm_bus_hz: Annotated[float, _d("the arm bus's read-write cycle rate, Hz")] = 0.0
    error: Annotated[str, _d("why the status could not be read (empty: it was)")] = ""


class RecorderView(View, frozen=True, kw_only=True):
    """The flight record (MCAP)."""

    path: Annotated[str, _d("the file being written")]
    written: Annotated[int, _d("messages written")]
    dropped: Annotated[int, _d("messages dropped (its bounded queue was full)")]
    rate_hz: Annotated[float, _d("the rate the state is recorded at now, Hz")]


class LinkView(View, frozen=True, kw_only=True):
    """The operator link (the web front) as the core sees it."""

    up: Annotated[bool, _d("the web front's heartbeats arrive")]
    age_s: Annotated[float | None, _d("time since its last heartbeat, s (None: none yet)")]
    restarts: Annotated[int, _d("how often the web front was restarted")]


class AlertView(msgspec.Struct, frozen=True, kw_only=True):
    """One alert of the core's list (pliant.server.alerts)."""

    seq: Annotated[int, _d("its number, from 1, increasing")]
    t_wall: Annotated[float, _d("wall time of the event, s since the Unix epoch")]
    t_last: Annotated[float, _d("wall time of its latest repeat, s since the Unix epoch")]
    severity: Annotated[Severity, _d("info, warning or critical")]
    source: Annotated[str, _d("where it comes from (safety, folding, battery, mission, ...)")]
    text: Annotated[str, _d("what a person reads")]
    count: Annotated[int, _d("how often it happened (repeats fold into one alert)")] = 1
    latched: Annotated[bool, _d("a critical alert not yet acknowledged")] = False
    acked_by: Annotated[str, _d("who acknowledged it (empty: nobody yet)")] = ""
    acked_t: Annotated[float | None, _d("when, wall time, s since the Unix epoch")] = None
    replaces: Annotated[int, _d("the seq of the alert this one updates (0: a new alert)")] = 0


class FoldingDisplayView(msgspec.Struct, frozen=True, kw_only=True):
    """The folding level every screen shows, computed once in the core."""

    level: Annotated[FoldLevel, _d("the worst of the knee, ankle and (debounced) workspace bars")] = "ok"
    knee_level: Annotated[FoldLevel, _d("the knee margin's level")] = "ok"
    ankle_level: Annotated[FoldLevel, _d("the ankle margin's level")] = "ok"
    workspace: Annotated[bool, _d("a joint-limit or workspace caution is shown")] = False
    reason: Annotated[str, _d("why, a sentence (empty when ok)")] = ""
    last_critical: Annotated[str, _d("the newest critical level's reason, kept after it ended")] = ""
    last_critical_t: Annotated[float | None, _d("its wall time, s since the Unix epoch")] = None


class AlertsView(msgspec.Struct, frozen=True, kw_only=True):
    """The alerts in one snapshot (the list itself: ``GET /api/alerts``)."""

    seq: Annotated[int, _d("seq of the newest alert (0: none)")] = 0
    latched: Annotated[int, _d("critical alerts not yet acknowledged")] = 0
    folding: Annotated[FoldingDisplayView, _d("the folding level every screen shows")] = FoldingDisplayView()
    battery: Annotated[BatteryLevel, _d("the battery's level")] = "ok"


class Snapshot(View, frozen=True, kw_only=True):
    """Everything the UI and the API show, at one tick. Immutable: readers never see a half update.

    Frames (STYLE.md): W world (NED: z down, so altitude is ``-p_WB[2]``), B body (FRD, at the centre
    of mass), D the delta arm's base, E the end effector. SI units unless a suffix says otherwise."""

    seq: Annotated[
        int, _d("snapshot number, from 1 at the flight core's start (it restarts with it: see boot_id)")
    ]
    boot_id: Annotated[
        str, _d("the flight core's start: a new random id each time it starts (a restart changes it)")
    ] = ""
    t_s: Annotated[
        float, _d("the vehicle's clock, s: the simulator's time since its start, or the flight controller's")
    ]
    wall_time: Annotated[float, _d("wall-clock time of this snapshot, s since the Unix epoch (time.time())")]
    mono_time: Annotated[
        float,
        _d(
            "CLOCK_MONOTONIC of this snapshot, s (time.monotonic(); one clock for every process of the machine)"
        ),
    ]
    phase: Annotated[PhaseName, _d("the vehicle's phase")]
    armed: Annotated[bool, _d("the motors are armed")]
    landed: Annotated[bool, _d("on the ground")]
    link: Annotated[LinkState, _d("the flight controller link's health")]
    p_WB: Annotated[V3, _d("body position, W (NED), m")]
    v_WB: Annotated[V3, _d("body velocity, W (NED), m/s")]
    q_WB: Annotated[Q4, _d("body attitude, quaternion w, x, y, z (B to W)")]
    euler_deg: Annotated[V3, _d("body attitude as roll, pitch, yaw (ZYX), deg")]
    body_ref: Annotated[
        V3,
        _d(
            "the shaped body reference the controller holds (the target, ramped in take-off and landing), W (NED), m"
        ),
    ]
    p_WB_target: Annotated[V3, _d("the body target set, W (NED), m")]
    pitch_ref_deg: Annotated[float, _d("pitch reference, deg")]
    yaw_ref_deg: Annotated[float, _d("yaw reference, deg")]
    compensate: Annotated[bool, _d("the arm compensates the body's motion")]
    p_DE_ref: Annotated[V3, _d("the arm's reference: end effector in D, m")]
    p_DE_cmd: Annotated[V3, _d("what was commanded to the arm this tick, D, m")]
    p_DE_meas: Annotated[
        V3 | None, _d("forward kinematics of the measured hip angles, D, m (None: no arm state)")
    ]
    theta_meas: Annotated[V3, _d("measured hip angles, rad (project convention, pliant.control.delta)")]
    theta_cmd: Annotated[V3 | None, _d("commanded hip angles this tick, rad (None: none commanded)")]
    arm_clamped: Annotated[bool, _d("the arm's target was clamped into the workspace")]
    arm_reason: Annotated[str, _d("why it was clamped (empty: it was not)")]
    ee_W: Annotated[V3 | None, _d("end effector, W (NED), m, from the measured arm (None: no arm state)")]
    ee_ref_W: Annotated[V3, _d("the end effector's reference, W (NED), m")]
    stiffness_N_per_m: Annotated[
        float | None,
        _d(
            "the arm's physical stiffness at its measured configuration, N/m (it moves as contact compresses the arm)"
        ),
    ]
    stiffness_target_N_per_m: Annotated[float, _d("the stiffness of the commanded arm height, N/m")]
    arm_height_mm: Annotated[float | None, _d("the measured arm height along z_D, mm")]
    ee_error_m: Annotated[float | None, _d("distance between ee_W and ee_ref_W, m")]
    folding: Annotated[FoldingView | None, _d("the folding monitor this tick (None: no arm state)")]
    contact: Annotated[ContactView, _d("the robot's own estimate of the contact force")]
    actuators: Annotated[ActuatorsView | None, _d("the allocation's output this tick (None: none computed)")]
    battery: Annotated[BatteryView, _d("the flight battery")]
    servos: Annotated[tuple[ServoView, ...], _d("the arm servos, hip 1, 2, 3")]
    loop: Annotated[LoopStats, _d("the control loop's statistics")]
    teleop: Annotated[TeleopView, _d("the control holder's teleop deadman")]
    warnings: Annotated[tuple[str, ...], _d("current warnings, sentences")]
    safety: Annotated[SafetyView, _d("the safety state")]
    error: Annotated[str, _d("the tick's error, if one raised (empty: none)")]
    sim: Annotated[SimView | None, _d("the simulator's truth (None: not flying the simulator)")]
    devices: Annotated[DevicesView | None, _d("the drivers' status (None: not known)")]
    arm_torque_enabled: Annotated[bool, _d("the arm servos' torque is on")]
    killed: Annotated[bool, _d("the kill is latched (motors off until a reset)")]
    control: Annotated[ControlView, _d("the operator lock: who holds control, who acted last")]
    recorder: Annotated[RecorderView | None, _d("the flight record (None: not recording)")]
    operator_link: Annotated[LinkView, _d("the link to the web front, as the core sees it")]
    mission: Annotated[MissionView | None, _d("the running mission (None: none runs)")]
    alerts: Annotated[AlertsView, _d("the alerts' summary")] = AlertsView()
    arm_ref_change: Annotated[
        ArmRefChangeView, _d("what changed the arm's reference (and so its stiffness) last")
    ] = ArmRefChangeView()


class AlertMsg(Message, frozen=True, kw_only=True):
    """A new or changed alert, core -> every web process (which mirrors the core's list)."""

    alert: AlertView


class SnapshotMsg(Message, frozen=True, kw_only=True):
    snapshot: Snapshot


class SessionClosed(Message, frozen=True, kw_only=True):
    """Operator session ``session`` has ended (its socket closed, or its web process went away):
    the connections that joined it by its key end too. Sent to every web process."""

    session: int


CoreMessage = Welcome | Outcome | SnapshotMsg | PageNotice | SessionClosed | AlertMsg


# --- encoding ---------------------------------------------------------------------------------

_enc = msgspec.msgpack.Encoder()
_front_dec = msgspec.msgpack.Decoder(FrontMessage)
_core_dec = msgspec.msgpack.Decoder(CoreMessage)
_json_enc = msgspec.json.Encoder()
_snap_json_dec = msgspec.json.Decoder(Snapshot)


def encode(msg: Message) -> bytes:
    return _enc.encode(msg)


def decode_front(data: bytes) -> FrontMessage:
    """A front-to-core message; raises ``msgspec.ValidationError``/``DecodeError`` if malformed."""
    return _front_dec.decode(data)


def decode_core(data: bytes) -> CoreMessage:
    """A core-to-front message; raises ``msgspec.ValidationError``/``DecodeError`` if malformed."""
    return _core_dec.decode(data)


def snapshot_json(s: Snapshot) -> bytes:
    return _json_enc.encode(s)


def snapshot_from_json(data: bytes | str) -> Snapshot:
    return _snap_json_dec.decode(data)


def snapshot_dict(s: Snapshot) -> dict[str, Any]:
    """The snapshot as plain JSON-able Python (nested dicts and lists)."""
    return msgspec.to_builtins(s)
