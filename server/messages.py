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

from typing import Any, Literal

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
    """Arm height along z_D (mm); the lateral offset is kept."""

    height_mm: float


class Stiffness(Target, frozen=True, kw_only=True):
    """Arm stiffness (N/m): the arm moves to the height with that stiffness; the lateral offset is kept."""

    k_N_per_m: float


class EeTarget(Target, frozen=True, kw_only=True):
    """End-effector target in W (m); ``mode`` arm, body or auto (arm when it reaches, else body)."""

    p_WE: V3
    mode: Literal["auto", "arm", "body"] = "auto"
    clamp: bool = True

    @property
    def slot(self) -> str:
        return "ee"


class BodyTarget(Target, frozen=True, kw_only=True):
    """Body position target, NED (m)."""

    p_WB: V3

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
    """Why a command was refused, as data: ``kind`` principal (no such session, or a viewer),
    control (another principal holds control: ``by``, ``by_label``), protection (``name``: the
    safety state, ``landing`` or ``killed`` in force), resume (the stream must resume after
    protection ``name``), stale (a stream frame older than the deadman time), state (the phase or
    the vehicle does not allow it), invalid (the values)."""

    kind: Literal["principal", "control", "protection", "resume", "stale", "state", "invalid"]
    name: str = ""
    by: int = 0
    by_label: str = ""


class Applied(msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True):
    """What a command changed, as the core applied it (every field optional: a command sets those
    it changed). Arm: ``p_DE`` (D, m) with ``clamped`` and ``clamped_by_mm`` when the target was
    clamped into the workspace, ``stiffness_N_per_m``, ``height_mm``, ``k_N_per_m``; ``moved`` what an
    end-effector target moved (arm or body); body: ``p_WB`` (W, NED, m), ``pitch_deg``, ``yaw_deg``;
    ``torque``, ``compensate``; take-off ``altitude_m``; a landing's ``by`` (who); principals:
    ``session``, ``holder``, ``key`` (a new session's key); ``acknowledged`` (alerts)."""

    p_DE: tuple[float, float, float] | None = None
    clamped: bool | None = None
    clamped_by_mm: float | None = None
    stiffness_N_per_m: float | None = None
    height_mm: float | None = None
    k_N_per_m: float | None = None
    moved: Literal["arm", "body"] | None = None
    p_WB: tuple[float, float, float] | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None
    torque: bool | None = None
    compensate: bool | None = None
    altitude_m: float | None = None
    by: str | None = None
    session: int | None = None
    holder: int | None = None
    key: str | None = None
    acknowledged: int | None = None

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


class View(msgspec.Struct, frozen=True, kw_only=True):
    """Base of the snapshot's parts (untagged: nested in the snapshot)."""


class FoldingView(View, frozen=True, kw_only=True):
    """The critical-folding monitor's output at this tick (pliant.control.folding): ``level`` ok,
    caution or critical (joint-limit and workspace cautions included); ``knee_margin``,
    ``ankle_margin`` fractions (1 unloaded, 0 at the fold) and their levels ``knee_level``,
    ``ankle_level``; ``mode`` the nearer fold; ``load_N`` the fold-relevant load; the fold forces
    at this configuration; ``compression_to_fold_mm``; ``reason`` a sentence for the operator;
    ``unmeasured`` the identified fold law is extrapolated here (outside the fold tests' heights or
    load directions). The level every screen shows (debounced workspace cautions) is
    ``Snapshot.alerts.folding``."""

    level: str
    knee_margin: float
    ankle_margin: float
    knee_level: str = "ok"
    ankle_level: str = "ok"
    mode: str
    load_N: float
    knee_force_N: float
    ankle_force_N: float
    compression_to_fold_mm: float
    reason: str
    unmeasured: bool = False


class ActuatorsView(View, frozen=True, kw_only=True):
    T12_N: float
    T34_N: float
    T5_N: float
    alpha0_deg: float
    alpha1_deg: float
    omega_rad_s: tuple[float, ...]
    saturated: bool
    limited: tuple[str, ...]
    sent: bool


class BatteryView(View, frozen=True, kw_only=True):
    voltage_V: float
    remaining: float
    flight_time_remaining_s: float


class ServoView(View, frozen=True, kw_only=True):
    ok: bool
    fault: str
    temperature_C: float


class LoopStats(View, frozen=True, kw_only=True):
    rate_hz: float
    ticks: int
    period_mean_ms: float
    jitter_p50_ms: float
    jitter_p99_ms: float
    jitter_max_ms: float
    overruns: int
    tick_cost_p50_ms: float
    priority: str = ""


class TeleopView(View, frozen=True, kw_only=True):
    """The deadman of the control holder's teleop session: ``active`` when it has sent a teleop
    message; ``age_s`` since the last one was received; ``deadman_tripped`` while the hold is on."""

    active: bool
    deadman_tripped: bool
    session: int = 0
    age_s: float | None = None


class SafetyView(View, frozen=True, kw_only=True):
    """The safety state (pliant.server.safety: nominal, teleop_hold, fold_retract, operator_hold,
    arm_retract, arm_torque_off, link_hold, shutdown_landing, operator_landing, link_landing,
    killed), the reason it was entered, and its ``severity`` (info, warning, critical) as the core
    rates it: what every screen shows."""

    state: str
    reason: str
    severity: str = "info"


class ControlView(View, frozen=True, kw_only=True):
    """The operator lock: ``holder`` session id (0: nobody), its label and ``kind`` (console, teleop,
    script, mission), ``since`` (wall time, s since the epoch), open ``sessions``; ``last_by``: the
    principal whose command the core applied last (who moved the robot last), its label."""

    holder: int
    label: str
    since: float | None
    sessions: int
    kind: str = ""
    last_by: int = 0
    last_by_label: str = ""


class ContactView(View, frozen=True, kw_only=True):
    """The contact force on the end effector as the robot knows it: estimated from the arm servos'
    currents through the arm's statics (``source``). ``estimate_N`` is the push along the arm's axis
    (-f_z in D, >= 0): the force a mission regulates; ``estimate_D`` the whole vector (N, D). The
    folding monitor's ``load_N`` adds a weighted lateral part (see pliant.control.folding)."""

    estimate_N: float
    estimate_D: V3
    source: str = "servo currents"


class MissionView(View, frozen=True, kw_only=True):
    """The mission the web front runs (None when none runs)."""

    id: str
    name: str
    state: str
    step_index: int
    step_type: str
    progress: float
    message: str


class SurfaceView(View, frozen=True, kw_only=True):
    point_W: V3
    normal_W: V3


class SimView(View, frozen=True, kw_only=True):
    """The simulator's truth (only when the simulator flies the vehicle): what no real robot knows.
    ``contact_true_N`` the true normal contact force; ``ft_sensor_N`` what a force/torque sensor on
    the wall would read (the paper's way of measuring, with its noise)."""

    p_WB_true: V3
    ee_W_true: V3
    contact_true_N: float
    ft_sensor_N: float
    folded: str
    surface: SurfaceView | None


class DevicesView(View, frozen=True, kw_only=True):
    flight: str
    arm: str
    flight_mode: str = ""
    flight_events: tuple[str, ...] = ()
    flight_counters: dict[str, int] = {}
    arm_errors: tuple[str, ...] = ()
    arm_bus_hz: float = 0.0
    error: str = ""


class RecorderView(View, frozen=True, kw_only=True):
    """The flight record: file, messages written, messages dropped (bounded queue full)."""

    path: str
    written: int
    dropped: int
    rate_hz: float


class LinkView(View, frozen=True, kw_only=True):
    """The operator link (the web front) as the core sees it: ``up``, age of its last heartbeat."""

    up: bool
    age_s: float | None
    restarts: int


class AlertView(msgspec.Struct, frozen=True, kw_only=True):
    """One alert of the core's list (pliant.server.alerts). ``t_wall``: wall-clock time (s since the
    epoch) of the event, ``t_last`` of its latest repeat (``count``); ``latched``: a critical alert
    not yet acknowledged; ``acked_by``/``acked_t`` who acknowledged it and when; ``replaces``: the
    seq of the alert this one updates (0: a new alert)."""

    seq: int
    t_wall: float
    t_last: float
    severity: Literal["info", "warning", "critical"]
    source: str
    text: str
    count: int = 1
    latched: bool = False
    acked_by: str = ""
    acked_t: float | None = None
    replaces: int = 0


class FoldingDisplayView(msgspec.Struct, frozen=True, kw_only=True):
    """The folding level every screen shows, computed once in the core: ``level`` the worst of the
    knee, ankle and (debounced) workspace bars; ``knee_level``/``ankle_level`` the margins' levels;
    ``workspace`` a joint-limit or workspace caution shown; ``last_critical`` (and its wall time) the
    newest critical level's reason, kept."""

    level: str = "ok"
    knee_level: str = "ok"
    ankle_level: str = "ok"
    workspace: bool = False
    reason: str = ""
    last_critical: str = ""
    last_critical_t: float | None = None


class AlertsView(msgspec.Struct, frozen=True, kw_only=True):
    """The alerts in one snapshot: ``seq`` of the newest, how many criticals are ``latched`` (not
    yet acknowledged), the shown ``folding`` level, the ``battery`` level (ok, warning, critical)."""

    seq: int = 0
    latched: int = 0
    folding: FoldingDisplayView = FoldingDisplayView()
    battery: str = "ok"


class Snapshot(View, frozen=True, kw_only=True):
    """Everything the UI and the API show, at one tick. Immutable: readers never see a half update.

    Body state in W (NED): ``p_WB`` m, ``v_WB`` m/s, ``q_WB`` wxyz, ``euler_deg`` (roll, pitch, yaw).
    References: ``p_WB_target`` (the body target the operator set), ``body_ref`` (the shaped
    reference the controller holds: the target, ramped in take-off and landing), ``pitch_ref_deg``,
    ``yaw_ref_deg``; arm ``p_DE_ref`` (D, m), ``p_DE_cmd`` what was commanded this tick,
    ``p_DE_meas`` the FK of the measured angles; ``ee_W``/``ee_ref_W`` the end effector and its
    reference in W, ``ee_error_m`` the distance between them. ``stiffness_N_per_m`` is the arm's
    physical stiffness at its measured configuration (it moves as contact compresses the arm);
    ``stiffness_target_N_per_m`` the stiffness of the commanded height. ``contact`` is the robot's
    own estimate of the contact force; ``sim`` holds the simulator's truth when it flies."""

    seq: int
    t_s: float
    wall_time: float
    mono_time: float
    phase: str
    armed: bool
    landed: bool
    link: str
    p_WB: V3
    v_WB: V3
    q_WB: Q4
    euler_deg: V3
    body_ref: V3
    p_WB_target: V3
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
    stiffness_target_N_per_m: float
    arm_height_mm: float | None
    ee_error_m: float | None
    folding: FoldingView | None
    contact: ContactView
    actuators: ActuatorsView | None
    battery: BatteryView
    servos: tuple[ServoView, ...]
    loop: LoopStats
    teleop: TeleopView
    warnings: tuple[str, ...]
    safety: SafetyView
    error: str
    sim: SimView | None
    devices: DevicesView | None
    arm_torque_enabled: bool
    killed: bool
    control: ControlView
    recorder: RecorderView | None
    operator_link: LinkView
    mission: MissionView | None
    alerts: AlertsView = AlertsView()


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
