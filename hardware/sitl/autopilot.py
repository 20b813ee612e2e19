"""A MAVLink 2 autopilot on UDP in front of the simulator, and the ``pliant sitl`` rig.

:class:`SitlAutopilot` behaves like the paper's Pixhawk as far as a companion computer or a ground
station can tell: HEARTBEAT at 1 Hz (armed flag, custom mode), the state messages at their default
or requested rates (ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY, SYS_STATUS with the pre-arm
bit, BATTERY_STATUS, EXTENDED_SYS_STATE, HOME_POSITION), COMMAND_LONG / COMMAND_INT with
COMMAND_ACK (arm/disarm with pre-arm and in-air checks, set mode, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, autopilot capabilities), PARAM_REQUEST_LIST / READ / SET, REQUEST_DATA_STREAM, and
the two command streams:

* SET_ACTUATOR_CONTROL_TARGET drives the simulated actuators directly (``actuator`` mode);
* SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET feed its onboard pose controller
  (``setpoint`` mode; the same geometric controller and allocation as pliant's, standing in for the
  flight controller's).

Its own failsafe, like a real autopilot's: armed and no command stream for ``stream_timeout_s`` ->
hold position on the onboard controller; ``failsafe_land_s`` later -> land; landed and idle for
``auto_disarm_s`` -> disarm.

The simulator follows the wall clock, but never more than ``max_lag_s`` behind it: when the process
is starved (a busy machine), simulated time runs slower than the wall clock (``slipped_s`` says by
how much) instead of stepping the physics open loop through the whole stall, which no onboard
controller would survive (the commands stay what they were until the next control tick).

The socket binds ``bind`` (peers are learned when they send: pliant's ``udpout://``) and also sends to
every address in ``outs`` (a ground station listening, e.g. MAVSDK's ``udpin://``).
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from pliant.control import _fast  # noqa: E402
from pliant.control.allocation import allocate_tuple, setpoint_of_u  # noqa: E402
from pliant.control.errors import InvalidInputError  # noqa: E402
from pliant.control.params import Params  # noqa: E402
from pliant.control.pose import pose_tuple  # noqa: E402
from pliant.hardware.mavlink import FORCE_DISARM, actuators_of_controls  # noqa: E402

log = logging.getLogger("pliant.sitl.mavlink")
M = mavlink2

PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_AHRS
)
DEFAULT_RATES_HZ = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
STREAMABLE = {
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_ODOMETRY,
    M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_BATTERY_STATUS,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
}
# REQUEST_DATA_STREAM groups (MAVProxy asks for them) -> messages.
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS,),
}
PARAMS = {"SYSID_THISMAV": 1.0, "SITL_STREAM_TMO": 0.5, "SITL_FS_LAND": 5.0, "SITL_DISARM": 10.0}


class _Sink:
    """The MAVLink object's output: every datagram goes to every peer."""

    def __init__(self, ap: SitlAutopilot) -> None:
        self.ap = ap

    def write(self, buf: bytes) -> None:
        self.ap._sendto_all(bytes(buf))


@dataclass
class _Stream:
    interval_s: float
    next_t: float = 0.0


class SitlAutopilot:
    """See the module docstring. ``sim`` is shared with the servo emulator under ``lock``."""

    def __init__(
        self,
        sim: Any,
        lock: threading.Lock,
        params: Params,
        *,
        bind: tuple[str, int] = ("127.0.0.1", 14550),
        outs: tuple[tuple[str, int], ...] = (),
        signing_key: bytes | None = None,
        system_id: int = 1,
        stream_timeout_s: float = 0.5,
        failsafe_land_s: float = 5.0,
        auto_disarm_s: float = 10.0,
        control_rate_hz: float = 250.0,
        boot_perf: float | None = None,
        setpoint_mode: int | None = None,
        max_lag_s: float = 0.02,
    ) -> None:
        self.sim = sim
        self.lock = lock
        self.params = params
        self.system_id = system_id
        self.stream_timeout_s = stream_timeout_s
        # Like PX4: follow position setpoints only in this custom mode, which is granted only while a
        # setpoint stream runs (None: always follow them).
        self.setpoint_mode = setpoint_mode
        self._last_sp_rx: float | None = None
        self.failsafe_land_s = failsafe_land_s
        self.auto_disarm_s = auto_disarm_s
        self.control_dt = 1.0 / control_rate_hz
        self.max_lag_s = max_lag_s
        self.slipped_s = 0.0  # simulated time given up because the process was starved
        self.boot = time.perf_counter() if boot_perf is None else boot_perf
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError:
            self.sock.close()  # the port is taken: no half-made autopilot keeps the socket
            raise
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.outs = list(outs)
        self.peers: dict[tuple[str, int], float] = {}
        self.mav = M.MAVLink(_Sink(self), srcSystem=system_id, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        if signing_key is not None:
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.allow_unsigned_callback = None
            s.link_id = 0
            s.timestamp = int((time.time() - 1420070400) * 1e5)
        self.streams: dict[int, _Stream] = {k: _Stream(1.0 / v) for k, v in DEFAULT_RATES_HZ.items()}
        self.params_table = dict(PARAMS)
        self.custom_mode = 0
        self.prearm_ok = True  # tests flip it to see arming refused
        self.mode = "idle"  # idle | actuator | setpoint | hold | land
        self._act: tuple[float, float, float, float, float] | None = None
        self._sp: tuple[tuple[float, float, float], float, float] = ((0.0, 0.0, -1.0), 0.0, 0.0)
        self._sp_att: tuple[float, float] | None = None
        self._last_cmd_t: float | None = None
        self._hold: tuple[float, float, float] | None = None
        self._fs_t: float | None = None
        self._idle_since: float | None = None
        self._integral = (0.0, 0.0, 0.0)
        self._next_ctl = 0.0
        self._next_hb = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_wall = 0.0
        self._t0_sim = 0.0
        self.counters = {"rx": 0, "tx": 0, "bad": 0, "setpoints": 0, "actuators": 0}
        self.events: list[str] = []
        self.silent = False  # fault injection: stop sending (the link goes quiet)

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> SitlAutopilot:
        self._t0_wall = time.perf_counter()
        self._t0_sim = self.sim.t
        self._thread = threading.Thread(target=self._run, name="pliant-sitl-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.sock.close()

    def uri(self) -> str:
        host = self.sock.getsockname()[0]
        return f"udpout://{'127.0.0.1' if host == '0.0.0.0' else host}:{self.port}"

    def _event(self, text: str) -> None:
        self.events.append(text)
        log.info(text)

    # --- io -------------------------------------------------------------------------------------
    def _sendto_all(self, buf: bytes) -> None:
        if self.silent:
            return
        now = time.monotonic()
        for addr in [*self.outs, *[a for a, t in self.peers.items() if now - t < 10.0]]:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass  # a ground station that went away
        self.counters["tx"] += 1

    def _boot_ms(self) -> int:
        return int((time.perf_counter() - self.boot) * 1e3) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return int((time.perf_counter() - self.boot) * 1e6)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self.sock], [], [], 0.001)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if r:
                self._receive(now)
            try:
                self._tick(now)
            except Exception:
                log.exception("sitl autopilot tick")

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.peers[addr] = now
            try:
                msgs = self.mav.parse_buffer(data) or []
            except M.MAVError:
                self.counters["bad"] += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.counters["bad"] += 1
                    continue
                self.counters["rx"] += 1
                try:
                    self._handle(m, now)
                except Exception:
                    log.exception("sitl autopilot: %s", m.get_type())

    # --- simulation and onboard control ----------------------------------------------------------
    def _tick(self, now: float) -> None:
        with self.lock:
            target = self._t0_sim + (time.perf_counter() - self._t0_wall)
            behind = target - self.sim.t
            if behind > self.max_lag_s:  # starved: give the excess up (see the module docstring)
                slip = behind - self.max_lag_s
                self._t0_sim -= slip
                self.slipped_s += slip
                target -= slip
            self.sim.advance_to(target)
        if now >= self._next_ctl:
            self._next_ctl = now + self.control_dt
            self._control(now)
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self._heartbeat()
        for msg_id, st in self.streams.items():
            if st.interval_s > 0 and now >= st.next_t:
                st.next_t = max(st.next_t + st.interval_s, now)
                self._send_message(msg_id)

    def _control(self, now: float) -> None:
        sim = self.sim
        if not sim.armed:
            self.mode = "idle"
            self._integral = (0.0, 0.0, 0.0)
            return
        fresh = self._last_cmd_t is not None and now - self._last_cmd_t < self.stream_timeout_s
        if not fresh and self.mode in ("actuator", "setpoint"):
            with self.lock:
                p = sim.estimate()[0]
            self._hold = p
            self._fs_t = now
            self.mode = "hold"
            self._event("command stream lost: holding position")
        if self.mode == "hold" and self._fs_t is not None and now - self._fs_t > self.failsafe_land_s:
            self.mode = "land"
            self._event("failsafe: landing")
        if self.mode == "actuator" and self._act is not None:
            with self.lock:
                sim.command_actuators(*self._act)
            return
        if self.mode == "idle":
            with self.lock:
                landed = sim.landed
                p = sim.estimate()[0]
            self._hold = p
            if landed:
                self._idle_since = self._idle_since or now
                if now - self._idle_since > self.auto_disarm_s:
                    with self.lock:
                        sim.set_armed(False)
                    self._event("auto-disarm: landed and idle")
                    self._idle_since = None
                return
        self._idle_since = None
        if self.mode == "setpoint":
            ref, pitch, yaw = self._sp
        else:  # hold or land at the hold point
            ref = self._hold or (0.0, 0.0, 0.0)
            pitch, yaw = 0.0, 0.0
            if self.mode == "land":
                ref = (ref[0], ref[1], 1.0)  # below the ground: the gear stops it
                with self.lock:
                    if sim.landed:
                        sim.set_armed(False)
                        self.mode = "idle"
                        self._event("failsafe landing done: disarmed")
                        return
        self._fly(ref, pitch, yaw)

    def _fly(self, ref: tuple[float, float, float], pitch: float, yaw: float) -> None:
        P = self.params
        with self.lock:
            p, v, q, w = self.sim.estimate()
        R = _fast.quat_to_mat(q)
        wrench, *_rest, integ = pose_tuple(
            p,
            v,
            R,
            w,
            ref,
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            pitch,
            yaw,
            self._integral,
            self.control_dt,
            P.control,
            P.vehicle,
        )
        self._integral = integ
        u, _ = allocate_tuple(wrench, P.vehicle)
        with self.lock:
            self.sim.command_actuators(*setpoint_of_u(u, P.vehicle))

    # --- messages ---------------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.sim.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        state = M.MAV_STATE_ACTIVE if self.sim.armed else M.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            M.MAV_TYPE_VTOL_TILTROTOR, M.MAV_AUTOPILOT_GENERIC, base, self.custom_mode, state
        )

    def _send_message(self, msg_id: int) -> None:
        sim = self.sim
        with self.lock:
            p, v, q, w = sim.estimate()
            landed = sim.landed
            volt, rem = sim.battery_voltage(), sim.battery_remaining()
        mv = self.mav
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            mv.attitude_quaternion_send(self._boot_ms(), *q, *w, [0.0, 0.0, 0.0, 0.0])
        elif msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch, yaw = _fast.euler_of(_fast.quat_to_mat(q))
            mv.attitude_send(self._boot_ms(), roll, pitch, yaw, *w)
        elif msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            mv.local_position_ned_send(self._boot_ms(), *p, *v)
        elif msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            vb = _fast.mtv(_fast.quat_to_mat(q), v)  # ODOMETRY velocity is in the child (body) frame
            nan21 = [math.nan] + [0.0] * 20
            mv.odometry_send(
                self._boot_us(),
                M.MAV_FRAME_LOCAL_NED,
                M.MAV_FRAME_BODY_FRD,
                *p,
                list(q),
                *vb,
                *w,
                nan21,
                nan21,
                0,
                M.MAV_ESTIMATOR_TYPE_VISION,
                100,
            )
        elif msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            present = SENSORS | PREARM
            health = SENSORS | (PREARM if self._prearm()[0] else 0)
            mv.sys_status_send(
                present,
                present,
                health,
                300,
                round(volt * 1000),
                -1,
                round(rem * 100),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        elif msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            cells = [round(volt * 1000)] + [0xFFFF] * 9
            mv.battery_status_send(
                0,
                M.MAV_BATTERY_FUNCTION_ALL,
                M.MAV_BATTERY_TYPE_LIPO,
                2500,
                cells,
                -1,
                -1,
                -1,
                round(rem * 100),
            )
        elif msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            ls = M.MAV_LANDED_STATE_ON_GROUND if landed else M.MAV_LANDED_STATE_IN_AIR
            mv.extended_sys_state_send(M.MAV_VTOL_STATE_MC, ls)
        elif msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            mv.home_position_send(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        elif msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            )
            caps |= M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            mv.autopilot_version_send(caps, 1, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.system_id)

    def _prearm(self) -> tuple[bool, str]:
        if not self.prearm_ok:
            return False, "pre-arm check failed"
        if self.sim.battery_remaining() < 0.1:
            return False, "battery low"
        return True, ""

    def _ack(self, m: Any, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())

    def _handle(self, m: Any, now: float) -> None:
        t = m.get_type()
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if m.target_system not in (0, self.system_id):
                return
            self._command(m, now)
        elif t == "SET_ACTUATOR_CONTROL_TARGET":
            if m.target_system not in (0, self.system_id) or m.group_mlx != 0:
                return
            try:
                act = actuators_of_controls(list(m.controls), self.params.vehicle)
            except InvalidInputError as exc:
                self._event(f"actuator controls rejected: {exc}")
                return
            self._act = act
            self.counters["actuators"] += 1
            self._last_cmd_t = now
            if self.sim.armed:
                self.mode = "actuator"
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if m.target_system not in (0, self.system_id) or m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                return
            pos_ignored = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
            pos_ignored |= M.POSITION_TARGET_TYPEMASK_Z_IGNORE
            if m.type_mask & (M.POSITION_TARGET_TYPEMASK_FORCE_SET | pos_ignored):
                self._event(f"setpoint ignored: type mask {m.type_mask} (position setpoints only, no force)")
                return
            pos = (m.x, m.y, m.z)
            if not all(map(math.isfinite, pos)):
                return
            yaw = (
                m.yaw
                if math.isfinite(m.yaw) and not m.type_mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                else 0.0
            )
            pitch = self._sp_att[0] if self._sp_att is not None else 0.0
            self._sp = (pos, pitch, yaw)
            self.counters["setpoints"] += 1
            self._last_sp_rx = now
            if self.setpoint_mode is not None and self.custom_mode != self.setpoint_mode:
                return  # streamed, but not followed until the mode is switched
            self._last_cmd_t = now
            if self.sim.armed:
                self.mode = "setpoint"
        elif t == "SET_ATTITUDE_TARGET":
            q = tuple(m.q)
            if not all(map(math.isfinite, q)) or abs(math.sqrt(sum(x * x for x in q)) - 1.0) > 1e-3:
                return
            _, pitch, yaw = _fast.euler_of(_fast.quat_to_mat(q))
            self._sp_att = (pitch, yaw)
            pos, _, y = self._sp
            self._sp = (pos, pitch, y)
        elif t == "REQUEST_DATA_STREAM":
            for sid, ids in DATA_STREAMS.items():
                if m.req_stream_id in (sid, M.MAV_DATA_STREAM_ALL):
                    for i in ids:
                        rate = m.req_message_rate if m.start_stop else 0
                        self.streams[i] = _Stream(1.0 / rate if rate > 0 else 0.0)
        elif t == "PARAM_REQUEST_LIST":
            names = list(self.params_table)
            for k, name in enumerate(names):
                self.mav.param_value_send(
                    name.encode(), self.params_table[name], M.MAV_PARAM_TYPE_REAL32, len(names), k
                )
        elif t == "PARAM_REQUEST_READ":
            names = list(self.params_table)
            name = (
                m.param_id
                if m.param_index < 0
                else (names[m.param_index] if m.param_index < len(names) else "")
            )
            if name in self.params_table:
                self.mav.param_value_send(
                    name.encode(),
                    self.params_table[name],
                    M.MAV_PARAM_TYPE_REAL32,
                    len(names),
                    names.index(name),
                )
        elif t == "PARAM_SET":
            if m.param_id in self.params_table and math.isfinite(m.param_value):
                self.params_table[m.param_id] = float(m.param_value)
                names = list(self.params_table)
                self.mav.param_value_send(
                    m.param_id.encode(),
                    m.param_value,
                    M.MAV_PARAM_TYPE_REAL32,
                    len(names),
                    names.index(m.param_id),
                )

    def _command(self, m: Any, now: float) -> None:
        c = m.command
        sim = self.sim
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 == 1:
                ok, why = self._prearm()
                if not ok:
                    self._event(f"arming refused: {why}")
                    self._ack(m, c, M.MAV_RESULT_DENIED)
                    return
                if not sim.landed:
                    self._ack(m, c, M.MAV_RESULT_DENIED)
                    return
                with self.lock:
                    sim.set_armed(True)
                self.mode = "idle"
                self._idle_since = now
                self._last_cmd_t = None
                self._event("armed")
                self._ack(m, c, M.MAV_RESULT_ACCEPTED)
            else:
                if not sim.landed and int(m.param2) != FORCE_DISARM:
                    self._ack(m, c, M.MAV_RESULT_DENIED)
                    return
                with self.lock:
                    if int(m.param2) == FORCE_DISARM:
                        sim.kill()
                    else:
                        sim.set_armed(False)
                self.mode = "idle"
                self._event("disarmed")
                self._ack(m, c, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_DO_SET_MODE:
            mode = int(m.param2)
            streaming = self._last_sp_rx is not None and now - self._last_sp_rx < self.stream_timeout_s
            if mode == self.setpoint_mode and not streaming:
                self._event(f"mode {mode} refused: no setpoint stream")
                self._ack(m, c, M.MAV_RESULT_DENIED)
                return
            self.custom_mode = mode
            self._event(f"custom mode {mode}")
            self._ack(m, c, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(m.param1), m.param2
            if msg_id not in STREAMABLE or not math.isfinite(interval):
                self._ack(m, c, M.MAV_RESULT_DENIED)
                return
            if interval == 0:
                rate = DEFAULT_RATES_HZ.get(msg_id, 0.0)
                self.streams[msg_id] = _Stream(1.0 / rate if rate else 0.0)
            elif interval < 0:
                self.streams[msg_id] = _Stream(0.0)
            else:
                self.streams[msg_id] = _Stream(max(interval * 1e-6, 0.001))
            self._ack(m, c, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(m.param1)
            if msg_id not in STREAMABLE:
                self._ack(m, c, M.MAV_RESULT_DENIED)
                return
            self._ack(m, c, M.MAV_RESULT_ACCEPTED)
            self._send_message(msg_id)
        elif c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(m, c, M.MAV_RESULT_ACCEPTED)
            self._send_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        else:
            self._ack(m, c, M.MAV_RESULT_UNSUPPORTED)
