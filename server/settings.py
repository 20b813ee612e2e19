"""Server settings: command-line options, each also read from a ``PLIANT_*`` environment variable."""

from __future__ import annotations

import secrets
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """``pliant serve`` settings. Every field reads ``PLIANT_<NAME>`` (e.g. ``PLIANT_PORT``)."""

    model_config = SettingsConfigDict(env_prefix="PLIANT_", extra="ignore")

    backend: Literal["sim", "hardware"] = Field(
        "sim", description="sim (the built-in simulator) or hardware (set by --fc / --arm)"
    )
    # Real hardware (or `pliant sitl`): either side left unset runs on the simulator (bench tests).
    fc: str | None = Field(
        None, description="flight controller URI: serial:///dev/ttyACM0:921600, udpin://, udpout://, tcp://"
    )
    arm: str | None = Field(
        None, description="arm servo bus URI: dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3"
    )
    fc_mode: Literal["actuator", "setpoint"] = Field(
        "actuator", description="actuator: pliant runs pose control and allocation; setpoint: the FC does"
    )
    fc_setpoint_mode: int | None = Field(
        None,
        ge=0,
        le=2**31,
        description="setpoint mode: custom mode to request (PX4 offboard 6, ArduCopter guided 4)",
    )
    fc_signing_key: str | None = Field(
        None, description="MAVLink 2 signing key file (32 bytes, hex, or passphrase)"
    )
    fc_heartbeat_timeout_s: float = Field(
        1.5,
        ge=1.2,
        le=30.0,
        description="no heartbeat this long -> link lost (above the autopilot's 1 s heartbeat period, "
        "or the link flaps between heartbeats)",
    )
    fc_state_rate_hz: float = Field(
        250.0, ge=1.0, le=1000.0, description="attitude/position rate asked of the FC"
    )
    fc_odometry: bool = Field(
        False,
        description="ask for ODOMETRY (one message per state) instead of ATTITUDE_QUATERNION + LOCAL_POSITION_NED",
    )
    fc_tlog: bool = Field(True, description="write the raw MAVLink link to a .tlog next to the flight record")
    host: str = Field("127.0.0.1", description="address to bind (loopback by default)")
    tls_cert: str | None = Field(None, description="TLS certificate (PEM) for HTTPS and wss://")
    tls_key: str | None = Field(None, description="its private key (PEM)")
    tls_dir: str = Field(
        "~/.local/state/pliant/tls",
        description="where the self-signed certificate is kept (created when listening beyond loopback)",
    )
    insecure_http: bool = Field(
        False,
        description="listen beyond loopback over plain HTTP (the token then crosses the network in clear)",
    )
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 = any free port)")
    teleop_port: int | None = Field(
        None,
        ge=-1,
        le=65535,
        description="the teleop gateway's port (/ws/teleop in a process of its own; None = port + 1, "
        "or any free port when port is 0; 0 = any free port; -1 = no gateway)",
    )
    params: str | None = Field(None, description="robot parameter file (TOML); default: the shipped one")
    token: str | None = Field(None, description="operator token; generated and printed at start when unset")
    viewer_token: str | None = Field(
        None, description="viewer (read-only) token; generated and printed when unset"
    )
    control_rate_hz: float = Field(250.0, ge=10.0, le=2000.0, description="pose control, allocation, IK rate")
    viser_port: int = Field(0, ge=0, le=65535, description="viser's loopback port (0 = any free port)")
    ui: bool = Field(True, description="start the viser operator UI")
    # Simulator world.
    physics: Literal["builtin", "mujoco"] = Field(
        "builtin",
        description="the simulator's plant: builtin (the in-house rigid body + quasi-static arm, fast) or "
        "mujoco (the MuJoCo model of the robot built from its own description, hardware/sim/robot.toml: "
        "rotors, tilt servos, the origami arm's creases and contact with friction; never the controller's "
        "parameter file)",
    )
    sim_seed: int = Field(0, description="simulator seed")
    sim_gust_m_s: float = Field(0.0, ge=0.0, le=10.0, description="simulated gusts, m/s RMS")
    sim_surface_x_m: float | None = Field(
        1.2, description="a wall at this x (north, m) facing the robot; none: no wall"
    )
    sim_start_landed: bool = Field(True, description="start on the ground (take off from the UI or API)")
    # Safety limits on operator targets.
    geofence_xy_m: float = Field(10.0, gt=0.0, description="targets within |x|, |y| <= this, m")
    altitude_max_m: float = Field(5.0, gt=0.0, description="highest target altitude, m")
    altitude_min_m: float = Field(0.3, ge=0.0, description="lowest flying target altitude, m")
    pitch_max_deg: float = Field(30.0, gt=0.0, le=60.0, description="largest pitch reference, deg")
    deadman_s: float = Field(
        0.5, gt=0.0, le=10.0, description="teleop: no message from the control holder for this long -> hold"
    )
    operator_hold_s: float = Field(
        1.0, gt=0.0, le=30.0, description="operator link (web front) silent this long in flight -> hold"
    )
    operator_land_s: float = Field(
        10.0, ge=0.0, le=600.0, description="then, still silent this much longer -> land"
    )
    shutdown_timeout_s: float = Field(
        60.0, gt=0.0, le=600.0, description="SIGTERM in flight: land first, waiting at most this long"
    )
    shutdown_signal_settle_s: float = Field(
        0.3,
        ge=0.0,
        le=5.0,
        description="SIGTERM/SIGINT in flight: signals within this of the first are copies of it (a "
        "supervisor such as timeout or a shell forwards one and the group gets another), not the second "
        "signal that exits without landing; the landing has started meanwhile",
    )
    front_restart_s: float = Field(
        0.5, gt=0.0, le=60.0, description="a crashed web front is restarted after this (doubling to 10 s)"
    )
    rt_priority: int = Field(
        50, ge=0, le=99, description="flight core: SCHED_FIFO priority to ask for (0: normal scheduling)"
    )
    gateway_nice: int = Field(
        -5,
        ge=-19,
        le=0,
        description="teleop gateway: the nice value to ask for (0: ordinary), above the front and below "
        "the core. Measured under load (1): its read of a teleop message p95 3.1-4.1 ms at 0 and 2.4-2.7 ms "
        "at -5 (docs/benchmarks.md). SCHED_FIFO 1 gave 1.0 ms but slowed a browser on the same machine ~1.7x",
    )
    front_nice: int = Field(
        -3,
        ge=-19,
        le=0,
        description="web front: the nice value to ask for (0: ordinary), below the teleop gateway and the core, "
        "above ordinary processes (an onboard vision job, a build): the operator's HTTP, state streams and 3D "
        "view are not starved by them. Measured with two CPU-bound processes plus load (1): see docs/benchmarks.md",
    )
    link_hold_s: float = Field(
        3.0, gt=0.0, le=60.0, description="flight link lost: hold this long, then land"
    )
    battery_failsafe: Literal["land", "warn"] = Field(
        "land",
        description="the battery at its critical level (20 % or 60 s of flight left): land in flight and "
        "refuse arming and take-off (land), or only warn (warn)",
    )
    fold_auto_retract: bool = Field(
        True, description="critical folding level -> back off and retract the arm"
    )
    max_message_bytes: int = Field(65536, ge=1024, description="largest accepted request / websocket message")
    rate_limit_per_s: float = Field(
        500.0, gt=0.0, description="API requests per second per credential (operator, viewer)"
    )
    anon_rate_limit_per_s: float = Field(
        20.0, gt=0.0, description="requests per second without a valid credential, all such clients together"
    )
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="extra Host names this server answers to (besides the address connected to, loopback "
        "names and this machine's name); '*' for any",
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="browser Origins allowed besides the server's own, e.g. https://gcs.lab",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=300.0,
        description="an authenticated connection's next request's headers must arrive within this",
    )
    body_timeout_s: float = Field(
        10.0, gt=0.0, le=300.0, description="a request's body must arrive within this"
    )
    idle_timeout_s: float = Field(
        5.0, gt=0.0, le=300.0, description="idle keep-alive connections close after this"
    )
    # Admission (web/protocol.py): every connection is in one pool, by what it has shown.
    anon_max_connections: int = Field(
        64,
        ge=4,
        le=10000,
        description="connections that have not shown a valid credential, at most: full, a new one closes "
        "the oldest waiting one, so slowloris connections push out only each other",
    )
    anon_max_per_client: int = Field(
        16, ge=1, le=10000, description="of those, from one address at most (its oldest closes first)"
    )
    anon_header_timeout_s: float = Field(
        2.0,
        gt=0.0,
        le=60.0,
        description="a connection that has not shown a credential must finish a request's headers "
        "within this (a browser or a script sends them in one packet)",
    )
    anon_grace_s: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="a new connection is not closed to make room in the anonymous pool before this: a "
        "burst of connections is accepted before any is read, and the newest must not push out one whose "
        "headers are on their way (the operator's among them)",
    )
    anon_burst_max: int = Field(
        1024,
        ge=16,
        le=100000,
        description="anonymous connections at most even within their grace: beyond it the oldest waiting "
        "one closes whatever its age (a bound on file descriptors)",
    )
    operator_max_connections: int = Field(
        64,
        ge=2,
        le=10000,
        description="the operator's lane: its connections at most, which nothing else can take",
    )
    viewer_max_connections: int = Field(
        64, ge=1, le=10000, description="connections with the viewer token at most (then 503)"
    )
    viewer_max_per_client: int = Field(
        16,
        ge=1,
        le=10000,
        description="connections with the viewer token from one address at most (then 503)",
    )
    record_dir: str = Field("records", description="flight records (MCAP) go here; empty: no record")
    state_dir: str = Field(
        "~/.local/state/pliant", description="missions kept across restarts go here; empty: in memory only"
    )
    record_rate_hz: float = Field(
        50.0, gt=0.0, le=1000.0, description="state snapshots recorded per second in flight"
    )
    record_ground_rate_hz: float = Field(
        5.0, gt=0.0, le=1000.0, description="state snapshots recorded per second on the ground"
    )
    record_file_max_mb: float = Field(
        256.0, ge=1.0, description="a record file this large continues in the next"
    )
    record_max_mb: float = Field(
        2048.0, ge=1.0, description="the records directory's cap: the oldest records are removed above it"
    )
    record_space_min_minutes: float = Field(
        10.0,
        ge=0.0,
        le=1440.0,
        description="take-off warns (on the console and in its answer) when the records directory has room "
        "for fewer minutes of flight record than this, at the flight record rate (a nearly full SD card "
        "would otherwise stop the record mid-flight, told only then); 0: no check",
    )
    record_space_refuse_takeoff: bool = Field(
        False,
        description="with too little room for the flight record (record_space_min_minutes), refuse the "
        "take-off (409) instead of only warning: for flights whose record is the point (experiments)",
    )
    announce_stop: bool = Field(
        False, description="print a line when the server has shut down (the CLI sets it)"
    )

    @property
    def tls(self) -> bool:
        """Whether the web front serves HTTPS (a certificate given, or made for a non-loopback bind)."""
        return bool(self.tls_cert and self.tls_key)

    @model_validator(mode="after")
    def _hardware(self) -> Settings:
        if self.fc or self.arm:
            self.backend = "hardware"
        elif self.backend == "hardware":
            raise ValueError("the hardware backend needs --fc and/or --arm")
        return self

    @field_validator("sim_surface_x_m", mode="before")
    @classmethod
    def _none_surface(cls, v: object) -> object:
        return None if isinstance(v, str) and v.strip().lower() in ("", "none", "off") else v

    def resolved_token(self) -> tuple[str, bool]:
        """(token, generated?)"""
        if self.token:
            return self.token, False
        return secrets.token_urlsafe(24), True
