"""Flight-controller driver: MAVLink 2 through pymavlink.

URIs (``--fc``): ``serial:///dev/ttyACM0:921600``, ``udpin://0.0.0.0:14550`` (listen; the flight
controller sends first), ``udpout://127.0.0.1:14550`` (send first: ``pliant sitl``), ``tcp://host:port``,
``tcpin://host:port``. pliant speaks MAVLink 2 as an onboard computer (component 191, the autopilot's
system id), optionally signed (``signing_key``: a file holding 32 raw bytes, 64 hex digits, or a
passphrase that is hashed with SHA-256 as MAVProxy's ``signing setup`` does).

One thread owns the connection (the MAVLink object is not thread-safe for sending). It reads
everything, converts at the boundary (ATTITUDE_QUATERNION is already body FRD in local NED, as the
project's frames; ODOMETRY's body-frame velocity is rotated to W), asks for the state messages it needs
with SET_MESSAGE_INTERVAL, sends a 1 Hz heartbeat, streams commands, and supervises the link: no
heartbeat within ``heartbeat_timeout_s`` is ``LOST`` (the safety logic holds, then lands), and when
heartbeats return the streams are requested again. A serial link that fails is reopened.

Command modes (``mode``):

* ``actuator``: pliant runs pose control and allocation; every control tick's command goes out at
  once as SET_ACTUATOR_CONTROL_TARGET (group 0), normalised by :func:`actuator_controls`: channels
  0..3 rotors 1..4 as speed fractions ``w / w_max`` (thrust ~ w^2), 4 the tail rotor as a signed
  fraction, 5..6 the tilts as ``alpha / tilt_max``, 7 unused (0). For firmware that accepts them (PX4
  stopped honouring this message around v1.14; the paper's Pixhawk runs custom firmware).
* ``setpoint``: the flight controller runs the pose loop (as on the paper's Pixhawk): pliant streams
  SET_POSITION_TARGET_LOCAL_NED (position + yaw) and SET_ATTITUDE_TARGET (the pitch/yaw attitude)
  at ``setpoint_rate_hz`` whatever the operator does, since PX4 offboard and ArduPilot guided time
  out without a steady stream.

Arm and disarm go through COMMAND_LONG and wait for COMMAND_ACK, with retries; a refusal raises
:class:`pliant.hardware.backend.BackendError` naming the MAV_RESULT. The raw link (both directions) is
written to a ``.tlog`` (8-byte big-endian microsecond timestamp + packet) that pymavlink's
``mavlogdump.py`` reads.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import logging
import math
import os
import select
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink loads: the v2 dialect (ODOMETRY, signing)

from pymavlink import mavutil  # noqa: E402

from pliant.control import _fast  # noqa: E402
from pliant.control.errors import InvalidInputError  # noqa: E402
from pliant.hardware.backend import (  # noqa: E402
    ActuatorCommand,
    BackendError,
    DeviceTimeout,
    FlightBackend,
    LinkLost,
    LinkStatus,
    PoseSetpoint,
    VehicleState,
)

log = logging.getLogger("pliant.mavlink")
mav = mavutil.mavlink
if mav.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - someone imported pymavlink without MAVLINK20
    raise ImportError("pymavlink was loaded with MAVLink 1; set MAVLINK20=1 before importing it")

COMP_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
FORCE_DISARM = 21196
# Position + yaw: ignore velocity, acceleration and yaw rate = 2552 (derived from the enum; the
# often-quoted 4088 also ignores yaw, and the FORCE_SET bit would make PX4 drop the setpoint).
TYPEMASK_POSITION_YAW = (
    mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
TYPEMASK_ATTITUDE_ONLY = (
    mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
)


def result_name(code: int) -> str:
    e = mav.enums["MAV_RESULT"].get(code)
    return e.name.removeprefix("MAV_RESULT_") if e is not None else str(code)


# --- URIs, keys, conversions (pure) ------------------------------------------------------------


@dataclass(frozen=True)
class FcURI:
    device: str  # what mavutil.mavlink_connection takes
    baud: int = 115200
    kind: str = "udpout"


def parse_fc_uri(uri: str) -> FcURI:
    u = urlsplit(uri)
    scheme = u.scheme
    if scheme == "serial":
        path = (u.netloc + u.path) if u.netloc else u.path
        baud = 921600
        if ":" in path:
            path, _, b = path.rpartition(":")
            try:
                baud = int(b)
            except ValueError:
                raise InvalidInputError(f"flight controller URI: bad baud rate {b!r} in {uri!r}") from None
        if not path:
            raise InvalidInputError(f"flight controller URI names no device: {uri!r}")
        if baud <= 0 or baud > 12_000_000:
            raise InvalidInputError(f"flight controller URI: baud {baud} out of range")
        return FcURI(path, baud, "serial")
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        if not u.hostname or u.port is None:
            raise InvalidInputError(f"flight controller URI needs host:port: {uri!r}")
        return FcURI(f"{scheme}:{u.hostname}:{u.port}", kind=scheme)
    raise InvalidInputError(
        f"flight controller URI must be serial://, udpin://, udpout://, tcp:// or tcpin://, got {uri!r}"
    )


def load_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key from a file: 32 raw bytes, 64 hex digits, or a passphrase (SHA-256)."""
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode("utf-8", "replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if not text:
        raise InvalidInputError(f"signing key file {path} is empty")
    return hashlib.sha256(text.encode()).digest()


def actuator_controls(cmd: ActuatorCommand, v: Any) -> list[float]:
    """The seven actuator outputs, normalised for SET_ACTUATOR_CONTROL_TARGET (8 channels)."""
    w_group = lambda T: math.sqrt(max(T, 0.0) / (2.0 * v.k_f)) / v.omega_max  # noqa: E731
    w_tail = math.copysign(math.sqrt(abs(cmd.T5) / v.k_f_rear), cmd.T5) / v.omega_max
    c = [
        w_group(cmd.T12),
        w_group(cmd.T12),
        w_group(cmd.T34),
        w_group(cmd.T34),
        w_tail,
        cmd.alpha0 / v.tilt_max,
        cmd.alpha1 / v.tilt_max,
        0.0,
    ]
    return [min(max(x, -1.0), 1.0) for x in c]


def actuators_of_controls(
    c: list[float] | tuple[float, ...], v: Any
) -> tuple[float, float, float, float, float]:
    """Inverse of :func:`actuator_controls` (the flight-controller side): (T12, T34, T5, alpha0, alpha1).
    Raises InvalidInputError for non-finite or out-of-range channels."""
    if len(c) < 7 or not all(math.isfinite(x) for x in c[:7]):
        raise InvalidInputError(f"actuator controls must be 7+ finite channels, got {c}")
    if any(abs(x) > 1.0 + 1e-6 for x in c[:7]) or any(x < -1e-6 for x in c[:4]):
        raise InvalidInputError(f"actuator controls out of range: {c}")
    T = lambda x: v.k_f * (max(x, 0.0) * v.omega_max) ** 2  # noqa: E731  per rotor
    T12 = T(c[0]) + T(c[1])
    T34 = T(c[2]) + T(c[3])
    w5 = c[4] * v.omega_max
    T5 = math.copysign(v.k_f_rear * w5 * w5, w5)
    return T12, T34, T5, c[5] * v.tilt_max, c[6] * v.tilt_max


def quat_pitch_yaw(pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """wxyz of R = Rz(yaw) Ry(pitch) (roll 0), the attitude the pose reference asks for."""
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cp * cy, -sp * sy, sp * cy, cp * sy)


# --- the driver ------------------------------------------------------------------------------


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    future: concurrent.futures.Future[int]
    tries_left: int
    next_send: float = 0.0
    confirmation: int = 0


_V3 = tuple[float, float, float]
# (t_s, p, v, q, w): replaced as one tuple per message, so a reader never mixes two messages' fields.
_Kinematics = tuple[float, _V3, _V3, tuple[float, float, float, float], _V3]


@dataclass
class _Telemetry:
    kin: _Kinematics = (0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    armed: bool = False
    landed: bool = True
    battery_V: float = 0.0
    battery_remaining: float = 0.0
    last_heartbeat: float | None = None
    last_state: float | None = None
    seen: set[str] = field(default_factory=set)


class MavlinkFlight(FlightBackend):
    """The flight controller over MAVLink. Starts its thread at construction (``start=False`` for
    tests that drive :meth:`start` themselves)."""

    def __init__(
        self,
        uri: str,
        params: Any,
        *,
        mode: str = "actuator",
        signing_key: bytes | None = None,
        tlog: str | Path | None = None,
        heartbeat_timeout_s: float = 1.5,
        state_rate_hz: float = 250.0,
        odometry: bool = False,
        setpoint_rate_hz: float = 50.0,
        ack_timeout_s: float = 0.4,
        retries: int = 3,
        system_id: int = 1,
        setpoint_custom_mode: int | None = None,
        start: bool = True,
    ) -> None:
        if mode not in ("actuator", "setpoint"):
            raise InvalidInputError(f"flight controller mode must be actuator or setpoint, got {mode!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise InvalidInputError("a MAVLink 2 signing key has 32 bytes")
        self.uri = parse_fc_uri(uri)
        self.params = params
        self.command_mode = mode
        self.signing_key = signing_key
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.state_rate_hz = state_rate_hz
        self.odometry = (
            odometry  # ask for ODOMETRY (us timestamps) instead of ATTITUDE_QUATERNION + LOCAL_POSITION_NED
        )
        self.setpoint_period = 1.0 / setpoint_rate_hz
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.system_id = system_id
        # setpoint mode: the custom mode that makes the autopilot follow setpoints (PX4 offboard = 6,
        # ArduCopter guided = 4), requested once the stream has run 0.5 s after arming (PX4 refuses
        # offboard without a stream). None: the autopilot is configured for it already.
        self.setpoint_custom_mode = setpoint_custom_mode
        self._mode_state = "idle"  # idle | pending | done
        self._sp_since: float | None = None
        self._next_mode_try = 0.0
        self.target: tuple[int, int] | None = None  # the autopilot's (system, component)
        self.tlog_path = Path(tlog) if tlog else None
        self._tlog: Any = None
        self._tel = _Telemetry()
        self._conn: Any = None
        self._pending: dict[int, _Pending] = {}
        self._outbox: deque[_Pending] = deque()
        self._act: ActuatorCommand | None = None
        self._act_new = False
        self._sp: PoseSetpoint | None = None
        self._kill = 0
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._thread: threading.Thread | None = None
        self._streams_requested = False
        self._t_boot = time.monotonic()
        self.events: deque[str] = deque(maxlen=100)  # STATUSTEXT and link changes, for the UI
        self.counters = {"rx": 0, "tx": 0, "bad": 0, "reconnects": 0}
        self.received: Counter[str] = Counter()  # messages taken from the flight controller, by type
        self.state_rx: deque[tuple[int, float]] = deque(maxlen=2000)  # (ODOMETRY/ATT time_usec, perf rx)
        self._cpu: deque[float] = deque(maxlen=2000)
        self._link = LinkStatus.LOST
        if start:
            try:
                self.start()
            except BaseException:
                self.close()  # the caller never gets the object: release the wake pipe here
                raise

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._connect()
        self._thread = threading.Thread(target=self._run, name="pliant-mavlink", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._poke()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:
                pass
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        # Once only: a second close() must not close whatever file has reused these numbers since.
        fds, self._wake_r, self._wake_w = (self._wake_r, self._wake_w), -1, -1
        for fd in fds:
            if fd >= 0:
                os.close(fd)

    def _connect(self) -> None:
        u = self.uri
        try:
            conn = mavutil.mavlink_connection(
                u.device,
                baud=u.baud,
                source_system=self.system_id,
                source_component=COMP_ID,
                autoreconnect=False,
            )
        except Exception as exc:
            raise BackendError(f"cannot open the flight controller link {u.device}: {exc}") from None
        try:
            conn.mav.robust_parsing = True
            if self.signing_key is not None:
                conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=None)
            if self.tlog_path is not None and self._tlog is None:
                self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
                self._tlog = open(self.tlog_path, "ab")  # noqa: SIM115 - closed in close()
        except BaseException:
            conn.close()
            raise
        self._conn = conn

    def _poke(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    # --- backend interface (any thread) --------------------------------------------------------
    def read_state(self) -> VehicleState:
        t = self._tel
        t_s, p, v, q, w = t.kin
        return VehicleState(t_s, p, v, q, w, t.armed, t.landed, t.battery_V, t.battery_remaining, self._link)

    @property
    def link(self) -> LinkStatus:
        return self._link

    def send_actuators(self, cmd: ActuatorCommand) -> None:
        if self.command_mode != "actuator":
            raise BackendError("the flight controller link is in setpoint mode")
        self._act = cmd
        self._act_new = True
        self._poke()

    def send_setpoint(self, sp: PoseSetpoint) -> None:
        if self.command_mode != "setpoint":
            raise BackendError("the flight controller link is in actuator mode")
        self._sp = sp.validated()

    def command(self, command: int, *params: float, timeout_s: float | None = None) -> int:
        """COMMAND_LONG and wait for its ACK; returns the MAV_RESULT (raises on refusal or no answer)."""
        if self._link == LinkStatus.LOST:
            raise LinkLost("no heartbeat from the flight controller")
        fut = self._submit(command, params)
        wait = timeout_s if timeout_s is not None else self.ack_timeout_s * (self.retries + 1) + 1.0
        try:
            return fut.result(wait)
        except concurrent.futures.TimeoutError:
            raise DeviceTimeout(f"no COMMAND_ACK for command {command} within {wait:.1f} s") from None

    def arm(self) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self._tel.armed = True  # the next heartbeat confirms it

    def disarm(self) -> None:
        fut = self._submit(mav.MAV_CMD_COMPONENT_ARM_DISARM, (0,))
        fut.add_done_callback(self._report_failure("disarm"))

    def kill(self) -> None:
        try:
            self._kill = 3  # force-disarm sent three times by the owner thread, without waiting
            self._act = None
            self._sp = None
            self._poke()
        except Exception:  # must not raise
            log.exception("kill")

    def stats(self) -> dict[str, float]:
        cpu = sorted(self._cpu)
        return {
            **{k: float(v) for k, v in self.counters.items()},
            "cpu_us_median": cpu[len(cpu) // 2] * 1e6 if cpu else math.nan,
        }

    def _submit(self, command: int, params: tuple[float, ...]) -> concurrent.futures.Future[int]:
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if not all(map(math.isfinite, p)):
            raise InvalidInputError(f"command {command} parameters must be finite")
        fut: concurrent.futures.Future[int] = concurrent.futures.Future()
        self._outbox.append(_Pending(command, p, fut, self.retries + 1))
        self._poke()
        return fut

    def _report_failure(self, what: str) -> Callable[[concurrent.futures.Future[int]], None]:
        def done(f: concurrent.futures.Future[int]) -> None:
            exc = f.exception()
            if exc is not None:
                self._event(f"{what}: {exc}")

        return done

    def _event(self, text: str) -> None:
        if self.events and self.events[-1].split(" ", 1)[1] == text:
            return  # the same news again (a reconnect retrying every second): said once
        self.events.append(f"{time.strftime('%H:%M:%S')} {text}")
        log.warning("flight controller: %s", text)

    # --- owner thread ---------------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        self._conn.mav.send(msg)
        self.counters["tx"] += 1
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())

    def _run(self) -> None:
        next_hb = 0.0
        next_sp = 0.0
        last_flush = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(
                0.0, min(next_hb, next_sp if self._sp is not None else now + 0.05, now + 0.05) - now
            )
            try:
                fds = [self._conn.fd, self._wake_r] if self._conn is not None else [self._wake_r]
                r, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError, TypeError):
                r = []
                self._reconnect()
            c0 = time.thread_time()
            if self._wake_r in r:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    pass
            try:
                self._drain()
                now = time.monotonic()
                self._supervise(now)
                if self._kill:
                    self._send_kill()
                if now >= next_hb:
                    self._send(
                        self._conn.mav.heartbeat_encode(
                            mav.MAV_TYPE_ONBOARD_CONTROLLER,
                            mav.MAV_AUTOPILOT_INVALID,
                            0,
                            0,
                            mav.MAV_STATE_ACTIVE,
                        )
                    )
                    next_hb = now + 1.0
                self._commands(now)
                if self.target is not None:
                    if self._act_new and self._act is not None:
                        self._act_new = False
                        self._send_actuators(self._act)
                    if self._sp is not None and now >= next_sp:
                        self._send_setpoint(self._sp, now)
                        next_sp = now + self.setpoint_period
                    self._mode_switch(now)
                if self._tlog is not None and now - last_flush > 1.0:
                    self._tlog.flush()
                    last_flush = now
            except (OSError, ConnectionError) as exc:
                self._event(f"link error: {exc}")
                self._reconnect()
            except Exception:
                log.exception("mavlink thread")
            self._cpu.append(time.thread_time() - c0)

    def _reconnect(self) -> None:
        self._link = LinkStatus.LOST
        self._streams_requested = False
        try:
            if self._conn is not None:
                self._conn.close()
        except Exception:
            pass
        self._conn = None
        while not self._stop.is_set():
            try:
                self._connect()
                self.counters["reconnects"] += 1
                return
            except BackendError as exc:
                self._event(str(exc))
                self._stop.wait(1.0)

    def _drain(self) -> None:
        conn = self._conn
        while True:
            m = conn.recv_msg()
            if m is None:
                return
            t = m.get_type()
            if t == "BAD_DATA":  # unsigned, wrong key, replayed or corrupt
                self.counters["bad"] += 1
                continue
            self.counters["rx"] += 1
            if self._tlog is not None:
                self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + m.get_msgbuf())
            self._handle(m, t)

    def _handle(self, m: Any, t: str) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        tel = self._tel
        now = time.monotonic()
        if t == "HEARTBEAT":
            if self.target is None:
                if m.autopilot == mav.MAV_AUTOPILOT_INVALID or m.type in (
                    mav.MAV_TYPE_GCS,
                    mav.MAV_TYPE_ONBOARD_CONTROLLER,
                ):
                    return  # a ground station or another companion on a shared link
                self.target = src
                self._event(f"flight controller found: system {src[0]} component {src[1]}")
            if src != self.target:
                return
            self.received[t] += 1
            tel.last_heartbeat = now
            tel.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            return
        if self.target is None or src != self.target:
            return
        self.received[t] += 1
        if self.odometry and t in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"):
            pass  # the autopilot's default streams: the state is ODOMETRY's alone (one stamp, one message)
        elif t == "ATTITUDE_QUATERNION":
            q = (m.q1, m.q2, m.q3, m.q4)
            n = math.sqrt(sum(x * x for x in q))
            if math.isfinite(n) and n > 0.5:
                _, p_W, v_W, _, _ = tel.kin
                qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
                tel.kin = (m.time_boot_ms * 1e-3, p_W, v_W, qn, (m.rollspeed, m.pitchspeed, m.yawspeed))
                tel.last_state = now
        elif t == "LOCAL_POSITION_NED":
            t_s, _, _, q_WB, w_B = tel.kin
            tel.kin = (t_s, (m.x, m.y, m.z), (m.vx, m.vy, m.vz), q_WB, w_B)
            tel.last_state = now
        elif t == "ODOMETRY":
            self._odometry(m, now)
        elif t == "SYS_STATUS":
            if m.voltage_battery != 0xFFFF and "BATTERY_STATUS" not in tel.seen:
                tel.battery_V = m.voltage_battery * 1e-3
            if m.battery_remaining >= 0 and "BATTERY_STATUS" not in tel.seen:
                tel.battery_remaining = m.battery_remaining / 100.0
        elif t == "BATTERY_STATUS":
            cells = [c for c in m.voltages if c != 0xFFFF]
            if cells:
                tel.battery_V = sum(cells) * 1e-3
            if m.battery_remaining >= 0:
                tel.battery_remaining = m.battery_remaining / 100.0
        elif t == "EXTENDED_SYS_STATE":
            if m.landed_state != mav.MAV_LANDED_STATE_UNDEFINED:
                tel.landed = m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        elif t == "COMMAND_ACK":
            p = self._pending.get(m.command)
            if p is None:
                return
            if m.result == mav.MAV_RESULT_IN_PROGRESS:
                p.next_send = now + 5 * self.ack_timeout_s
                return
            del self._pending[m.command]
            if m.result == mav.MAV_RESULT_ACCEPTED:
                p.future.set_result(m.result)
            else:
                p.future.set_exception(
                    BackendError(f"flight controller refused command {m.command}: {result_name(m.result)}")
                )
        elif t == "STATUSTEXT":
            self._event(f"says: {m.text}")
        tel.seen.add(t)

    def _odometry(self, m: Any, now: float) -> None:
        tel = self._tel
        q = tuple(m.q)
        n = math.sqrt(sum(x * x for x in q))
        if not (math.isfinite(n) and n > 0.5):
            return
        qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        v = (m.vx, m.vy, m.vz)
        if m.child_frame_id in (mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_BODY_NED):
            v = _fast.mv(_fast.quat_to_mat(qn), v)  # body velocity -> W
        tel.kin = (m.time_usec * 1e-6, (m.x, m.y, m.z), v, qn, (m.rollspeed, m.pitchspeed, m.yawspeed))
        tel.last_state = now
        self.state_rx.append((m.time_usec, time.perf_counter()))

    def _supervise(self, now: float) -> None:
        tel = self._tel
        hb = tel.last_heartbeat
        if hb is None or now - hb > self.heartbeat_timeout_s:
            new = LinkStatus.LOST
        elif tel.last_state is None or now - tel.last_state > max(0.1, 5.0 / self.state_rate_hz):
            new = LinkStatus.DEGRADED
        else:
            new = LinkStatus.OK
        if new != self._link:
            if new == LinkStatus.LOST:
                self._event(
                    "link lost: no heartbeat" if hb is not None else "waiting for the flight controller"
                )
                self._streams_requested = False
            elif self._link == LinkStatus.LOST:
                self._event("link up")
            self._link = new
        if new != LinkStatus.LOST and not self._streams_requested and self.target is not None:
            self._request_streams()

    def _request_streams(self) -> None:
        self._streams_requested = True
        fast = 1e6 / self.state_rate_hz
        state = (
            [(mav.MAVLINK_MSG_ID_ODOMETRY, fast)]
            if self.odometry
            else [
                (mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, fast),
                (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, fast),
            ]
        )
        for msg_id, interval in (
            *state,
            (mav.MAVLINK_MSG_ID_SYS_STATUS, 5e5),
            (mav.MAVLINK_MSG_ID_BATTERY_STATUS, 1e6),
            (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5e5),
        ):
            fut = self._submit_now(mav.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval))
            fut.add_done_callback(self._report_failure(f"message interval for {msg_id}"))

    def _submit_now(self, command: int, params: tuple[float, ...]) -> concurrent.futures.Future[int]:
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        fut: concurrent.futures.Future[int] = concurrent.futures.Future()
        # Several SET_MESSAGE_INTERVALs share one command id: queue them one after another.
        self._outbox.append(_Pending(command, p, fut, self.retries + 1))
        return fut

    def _commands(self, now: float) -> None:
        if self.target is None:
            return
        # Start queued commands whose command id is free (one outstanding per id: ACKs carry only it).
        for _ in range(len(self._outbox)):
            p = self._outbox.popleft()
            if p.command in self._pending:
                self._outbox.append(p)
                continue
            self._pending[p.command] = p
        for cmd, p in list(self._pending.items()):
            if now < p.next_send:
                continue
            if p.tries_left == 0:
                del self._pending[cmd]
                p.future.set_exception(
                    DeviceTimeout(f"no COMMAND_ACK for command {cmd} after {self.retries + 1} tries")
                )
                continue
            self._send(
                self._conn.mav.command_long_encode(
                    self.target[0], self.target[1], cmd, p.confirmation, *p.params
                )
            )
            p.confirmation = min(p.confirmation + 1, 255)
            p.tries_left -= 1
            p.next_send = now + self.ack_timeout_s

    def _mode_switch(self, now: float) -> None:
        if self.setpoint_custom_mode is None or self.command_mode != "setpoint":
            return
        if not self._tel.armed or self._sp is None:
            self._mode_state, self._sp_since = "idle", None
            return
        self._sp_since = self._sp_since or now
        if self._mode_state != "idle" or now - self._sp_since < 0.5 or now < self._next_mode_try:
            return
        self._mode_state = "pending"
        fut = self._submit_now(
            mav.MAV_CMD_DO_SET_MODE, (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.setpoint_custom_mode)
        )

        def done(f: concurrent.futures.Future[int]) -> None:
            if f.exception() is None:
                self._mode_state = "done"
                self._event(f"custom mode {self.setpoint_custom_mode} set: following setpoints")
            else:
                self._mode_state = "idle"
                self._next_mode_try = time.monotonic() + 2.0
                self._event(f"mode switch refused: {f.exception()}")

        fut.add_done_callback(done)

    def _send_kill(self) -> None:
        self._kill -= 1
        if self.target is None:
            return
        c = self._conn.mav
        self._send(
            c.command_long_encode(
                self.target[0],
                self.target[1],
                mav.MAV_CMD_COMPONENT_ARM_DISARM,
                0,
                0,
                FORCE_DISARM,
                0,
                0,
                0,
                0,
                0,
            )
        )
        if self.command_mode == "actuator":
            self._send_actuators(ActuatorCommand(0.0, 0.0, 0.0, 0.0, 0.0))

    def _send_actuators(self, cmd: ActuatorCommand) -> None:
        assert self.target is not None
        ctl = actuator_controls(cmd, self.params.vehicle)
        usec = int((time.monotonic() - self._t_boot) * 1e6)
        self._send(
            self._conn.mav.set_actuator_control_target_encode(usec, 0, self.target[0], self.target[1], ctl)
        )

    def _send_setpoint(self, sp: PoseSetpoint, now: float) -> None:
        assert self.target is not None
        ms = int((now - self._t_boot) * 1e3) & 0xFFFFFFFF
        c = self._conn.mav
        x, y, z = sp.p_WB
        self._send(
            c.set_position_target_local_ned_encode(
                ms,
                self.target[0],
                self.target[1],
                mav.MAV_FRAME_LOCAL_NED,
                TYPEMASK_POSITION_YAW,
                x,
                y,
                z,
                0,
                0,
                0,
                0,
                0,
                0,
                sp.yaw,
                0,
            )
        )
        q = quat_pitch_yaw(sp.pitch, sp.yaw)
        self._send(
            c.set_attitude_target_encode(
                ms, self.target[0], self.target[1], TYPEMASK_ATTITUDE_ONLY, q, 0, 0, 0, 0
            )
        )
