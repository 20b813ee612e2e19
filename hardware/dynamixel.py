"""Arm driver: three Dynamixel XL-330 servos on Protocol 2.0 through dynamixel-sdk.

URI: ``dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3`` (options: ``latency_ms``, the SDK's
USB latency allowance, default 1; ``rate_hz``, the slowest cycle rate when no goal arrives, default
100; ``fault_ms``, how long reads may fail before it is a fault, default 50). One thread owns the port (dynamixel-sdk's PortHandler is not thread-safe);
the backend methods only exchange the latest goal and state with it.

Start-up: ping every ID and check its model (XL-330), torque off, position mode, the profile
velocity and acceleration from the parameter file, goal = present position, torque on. Per cycle,
triggered by each new goal (the control loop's rate) or by ``rate_hz`` at the least: one sync write of
the three goal positions and one sync read of present current, velocity and position (addresses
126..135, one 10-byte block), signed and converted with the joint calibration of the parameter file
(``arm_servo.zero_ticks``, ``direction``, ``torque_per_amp``).

Faults are typed (:class:`pliant.hardware.backend.ServoFault` kinds) and reported in
:class:`pliant.hardware.backend.ArmState.servos`: a timeout when reads fail for 50 ms (one lost reply
is noise; after each, the stale late reply is flushed: wait, then clear the port), a missing servo (found by pinging each after a failed sync read, since
one silent servo fails the read for every later one), and the hardware alert flag of a status packet
(the driver then reads Hardware Error Status: overload, overheating, input voltage, encoder,
electrical shock). Baud rate and Return Delay Time live in EEPROM and need torque off: set them
once with ``pliant arm-setup`` (:func:`arm_setup`).
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

from pliant.control.errors import InvalidInputError
from pliant.hardware.backend import V3, ArmBackend, ArmState, BackendError, ServoFault, ServoStatus

log = logging.getLogger("pliant.dynamixel")

# XL-330 control table (ROBOTIS e-manual, XL330-M288-T).
ADDR_BAUD = 8
ADDR_RETURN_DELAY = 9
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_HW_ERROR = 70
ADDR_GOAL_PWM = 100
ADDR_PROFILE_ACCEL = 108
ADDR_PROFILE_VEL = 112
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_CURRENT = 126  # 2 B signed mA, then velocity 128 (4 B), position 132 (4 B)
READ_BLOCK = 10
ADDR_PRESENT_TEMPERATURE = 146  # 1 B, deg C
POSITION_MODE = 3
MODELS = {1200: "XL330-M288-T", 1190: "XL330-M077-T"}
BAUD_REGISTER = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5, 4_000_000: 6}
TICKS_PER_REV = 4096
TICK_RAD = 2.0 * math.pi / TICKS_PER_REV
VEL_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
PWM_MAX = 885
HW_BITS = (
    (0x01, "voltage"),
    (0x04, "overheating"),
    (0x08, "encoder"),
    (0x10, "electrical shock"),
    (0x20, "overload"),
)


def decode_hardware_error(bits: int) -> str:
    """Hardware Error Status bits as fault names, most severe first ("" when none)."""
    names = [name for bit, name in reversed(HW_BITS) if bits & bit]
    return ", ".join(names)


@dataclass(frozen=True)
class Calibration:
    """Ticks <-> hip angle: ``theta = direction * (ticks - zero_ticks) * 2 pi / 4096``."""

    zero_ticks: tuple[float, float, float]
    direction: tuple[float, float, float]

    @classmethod
    def from_params(cls, a: Any) -> Calibration:
        return cls(tuple(a.zero_ticks), tuple(a.direction))

    def ticks_of(self, theta: V3 | list[float] | tuple[float, ...]) -> tuple[int, int, int]:
        z, d = self.zero_ticks, self.direction
        return tuple(round(z[i] + d[i] * theta[i] / TICK_RAD) for i in range(3))  # type: ignore[return-value]

    def theta_of(self, ticks: tuple[int, ...] | list[int]) -> V3:
        z, d = self.zero_ticks, self.direction
        return tuple(d[i] * (ticks[i] - z[i]) * TICK_RAD for i in range(3))  # type: ignore[return-value]


@dataclass(frozen=True)
class DxlURI:
    device: str
    baud: int = 1_000_000
    ids: tuple[int, int, int] = (1, 2, 3)
    latency_ms: float = 1.0
    rate_hz: float = 100.0
    fault_ms: float = 50.0


def parse_arm_uri(uri: str) -> DxlURI:
    """Parse ``dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3``; clear errors for anything else."""
    u = urlsplit(uri)
    if u.scheme != "dynamixel":
        raise InvalidInputError(f"arm URI must start with dynamixel://, got {uri!r}")
    device = (u.netloc + u.path) if u.netloc else u.path
    if not device:
        raise InvalidInputError(f"arm URI names no serial device: {uri!r}")
    q = {k: v[-1] for k, v in parse_qs(u.query, keep_blank_values=True).items()}
    unknown = set(q) - {"baud", "ids", "latency_ms", "rate_hz", "fault_ms"}
    if unknown:
        raise InvalidInputError(f"arm URI: unknown option(s) {sorted(unknown)}")
    try:
        baud = int(q.get("baud", 1_000_000))
        ids = tuple(int(x) for x in q.get("ids", "1,2,3").split(","))
        latency = float(q.get("latency_ms", 1.0))
        rate = float(q.get("rate_hz", 100.0))
        fault_ms = float(q.get("fault_ms", 50.0))
    except ValueError as exc:
        raise InvalidInputError(f"arm URI: {exc}") from None
    if baud not in BAUD_REGISTER:
        raise InvalidInputError(f"arm URI: baud {baud} is not an XL-330 rate ({sorted(BAUD_REGISTER)})")
    if len(ids) != 3 or len(set(ids)) != 3 or not all(0 <= i <= 252 for i in ids):
        raise InvalidInputError(f"arm URI: ids must be three distinct IDs in 0..252, got {ids}")
    if not (math.isfinite(latency) and 0.0 <= latency <= 100.0):
        raise InvalidInputError(f"arm URI: latency_ms must be in [0, 100], got {latency}")
    if not (math.isfinite(rate) and 1.0 <= rate <= 2000.0):
        raise InvalidInputError(f"arm URI: rate_hz must be in [1, 2000], got {rate}")
    if not (math.isfinite(fault_ms) and 0.0 <= fault_ms <= 5000.0):
        raise InvalidInputError(f"arm URI: fault_ms must be in [0, 5000], got {fault_ms}")
    return DxlURI(device, baud, (ids[0], ids[1], ids[2]), latency, rate, fault_ms)


def _sdk(latency_ms: float) -> Any:
    import dynamixel_sdk
    from dynamixel_sdk import port_handler

    # The SDK's timeouts add 2 x LATENCY_TIMER ms: 16 ms by default, which makes every timeout (and a
    # missing servo) cost 34 ms of bus time. The USB adapter's own latency timer should be 1 ms too.
    port_handler.LATENCY_TIMER = latency_ms
    return dynamixel_sdk


def _s32(v: int) -> int:
    return v - (1 << 32) if v & 0x80000000 else v


def _s16(v: int) -> int:
    return v - (1 << 16) if v & 0x8000 else v


class Bus:
    """The port and packet handler with checked helpers (owner thread only)."""

    def __init__(self, device: str, baud: int, latency_ms: float = 1.0) -> None:
        sdk = _sdk(latency_ms)
        self.sdk = sdk
        self.port = sdk.PortHandler(device)
        self.ph = sdk.PacketHandler(2.0)
        self.device = device
        try:
            ok = self.port.openPort()
        except Exception as exc:  # pyserial raises SerialException for a missing device
            raise BackendError(f"cannot open {device}: {exc}") from None
        if not ok:
            raise BackendError(f"cannot open {device}")
        if not self.port.setBaudRate(baud):
            self.port.closePort()
            raise BackendError(f"cannot set {device} to {baud} baud")

    def close(self) -> None:
        try:
            self.port.closePort()
        except Exception:
            pass

    def wait_readable(self) -> None:
        """Sleep in select() until the reply starts (or the SDK's timeout passes): the SDK's own read
        loop busy-waits, which would burn a core and hold the interpreter for the whole bus time."""
        ser = getattr(self.port, "ser", None)
        if ser is None or ser.in_waiting:
            return
        left_ms = self.port.packet_timeout - self.port.getTimeSinceStart()
        if left_ms > 0:
            select.select([ser.fileno()], [], [], left_ms / 1e3)

    def flush_stale(self) -> None:
        """After a timeout the late reply arrives later and would be read as the next answer."""
        time.sleep(0.003)
        self.port.clearPort()

    def ping(self, dxl_id: int, tries: int = 1) -> int | None:
        for _ in range(tries):
            model, res, _ = self.ph.ping(self.port, dxl_id)
            if res == self.sdk.COMM_SUCCESS:
                return int(model)
            self.flush_stale()
        return None

    def write(self, dxl_id: int, addr: int, size: int, value: int, tries: int = 3) -> None:
        """Write and check the status; a lost reply is retried (writes here are idempotent)."""
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        for k in range(tries):
            res, err = fn(self.port, dxl_id, addr, value & ((1 << (8 * size)) - 1))
            if res == self.sdk.COMM_SUCCESS:
                break
            self.flush_stale()
            if k == tries - 1:
                raise ServoFault(dxl_id, "timeout", f"write {addr}: {self.ph.getTxRxResult(res)}")
        if err & 0x7F:
            raise ServoFault(dxl_id, "setup", f"write {addr}={value}: {self.ph.getRxPacketError(err)}")

    def read(self, dxl_id: int, addr: int, size: int, tries: int = 3) -> tuple[int, int]:
        """(value, error byte) unsigned; a lost reply is retried."""
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[size]
        for _ in range(tries):
            val, res, err = fn(self.port, dxl_id, addr)
            if res == self.sdk.COMM_SUCCESS:
                return int(val), int(err)
            self.flush_stale()
        raise ServoFault(dxl_id, "timeout", f"read {addr}: {self.ph.getTxRxResult(res)}")


class DynamixelArm(ArmBackend):
    """The arm's servo bus. ``DynamixelArm(uri, params)`` opens and sets up the servos (raises
    :class:`ServoFault` or :class:`BackendError` with the reason) and starts the bus thread."""

    def __init__(self, uri: str | DxlURI, params: Any, *, start: bool = True) -> None:
        self.uri = parse_arm_uri(uri) if isinstance(uri, str) else uri
        self.params = params
        self.cal = Calibration.from_params(params.arm_servo)
        self.kt = params.arm_servo.torque_per_amp
        self.ids = self.uri.ids
        d = params.delta
        lo = self.cal.ticks_of((d.theta_min,) * 3)
        hi = self.cal.ticks_of((d.theta_max,) * 3)
        self._tick_lo = tuple(min(a, b) for a, b in zip(lo, hi, strict=True))
        self._tick_hi = tuple(max(a, b) for a, b in zip(lo, hi, strict=True))
        for k in range(3):
            if self._tick_lo[k] < 0 or self._tick_hi[k] >= TICKS_PER_REV:
                raise InvalidInputError(
                    f"arm_servo calibration maps joint {k + 1}'s range outside 0..4095 ticks "
                    f"({self._tick_lo[k]}..{self._tick_hi[k]}): fix zero_ticks"
                )
        self._goal: tuple[int, int, int] | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._jobs: deque[tuple[Callable[[], Any], threading.Event | None]] = deque()
        self._faults: dict[int, str] = {}
        self._hw: dict[int, str] = {}
        self._temps = [25.0, 25.0, 25.0]
        self._torque = False
        self._fail_since: float | None = None
        self._next_locate = 0.0
        self.fault_after_s = self.uri.fault_ms * 1e-3  # reads failing this long make a timeout fault
        self._cycles = 0
        self._cycle_times: deque[float] = deque(maxlen=500)
        self._cpu: deque[float] = deque(maxlen=500)
        self.errors: deque[str] = deque(maxlen=50)
        self._state: ArmState | None = None
        self._thread: threading.Thread | None = None
        self.bus: Bus | None = None
        if start:
            self.open()
            self.start()

    # --- setup --------------------------------------------------------------------------------
    def open(self) -> None:
        bus = Bus(self.uri.device, self.uri.baud, self.uri.latency_ms)
        try:
            self._setup(bus)
        except Exception:
            bus.close()
            raise
        self.bus = bus

    def _setup(self, bus: Bus) -> None:
        p = self.params.arm_servo
        for i in self.ids:
            model = bus.ping(i, tries=3)
            if model is None:
                raise ServoFault(
                    i,
                    "missing",
                    f"no answer at {self.uri.baud} baud on {self.uri.device} (new servos "
                    "run at 57600 baud: run `pliant arm-setup`)",
                )
            if model not in MODELS:
                raise ServoFault(
                    i, "wrong model", f"model number {model}, expected an XL-330 {sorted(MODELS)}"
                )
        for i in self.ids:
            hw, _ = bus.read(i, ADDR_HW_ERROR, 1)
            if hw:
                raise ServoFault(
                    i, decode_hardware_error(hw) or "hardware error", "reboot the servo (power cycle)"
                )
            bus.write(i, ADDR_TORQUE_ENABLE, 1, 0)
            mode, _ = bus.read(i, ADDR_OPERATING_MODE, 1)
            if mode != POSITION_MODE:
                bus.write(i, ADDR_OPERATING_MODE, 1, POSITION_MODE)
            rdt, _ = bus.read(i, ADDR_RETURN_DELAY, 1)
            if rdt:
                log.warning("servo %d: Return Delay Time %d us (run `pliant arm-setup` to set 0)", i, 2 * rdt)
            bus.write(i, ADDR_PROFILE_ACCEL, 4, p.profile_acceleration)
            bus.write(i, ADDR_PROFILE_VEL, 4, p.profile_velocity)
            bus.write(i, ADDR_GOAL_PWM, 2, PWM_MAX)
        present = None
        for _ in range(3):
            present = self._read_block(bus)
            if present is not None:
                break
        if present is None:
            raise ServoFault(self.ids[0], "timeout", "no answer to the first sync reads")
        ticks = tuple(present[i][2] for i in range(3))
        for k, i in enumerate(self.ids):
            t = min(max(ticks[k], self._tick_lo[k]), self._tick_hi[k])
            bus.write(i, ADDR_GOAL_POSITION, 4, t)  # hold where it is (within the joint range)
            bus.write(i, ADDR_TORQUE_ENABLE, 1, 1)
        self._torque = True
        self._publish(present, time.monotonic())

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="pliant-dynamixel-bus", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self.bus is not None:
            self.bus.close()
            self.bus = None

    # --- backend interface --------------------------------------------------------------------
    def read_state(self) -> ArmState:
        s = self._state
        if s is None:
            raise BackendError("arm not started")
        return s

    def send_joint_targets(self, theta: V3) -> None:
        if len(theta) != 3 or not all(map(math.isfinite, theta)):
            raise InvalidInputError(f"joint targets must be three finite angles, got {theta}")
        ticks = self.cal.ticks_of(theta)
        for k in range(3):
            if not self._tick_lo[k] <= ticks[k] <= self._tick_hi[k]:
                raise InvalidInputError(
                    f"joint {k + 1} target {math.degrees(theta[k]):.2f} deg is outside the joint range"
                )
        self._goal = ticks
        self._wake.set()

    def set_torque(self, enabled: bool) -> None:
        self._job(lambda: self._apply_torque(bool(enabled)))

    def limit_torque(self, fraction: float) -> None:
        f = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        self._job(lambda: self._for_all(ADDR_GOAL_PWM, 2, round(PWM_MAX * f)))

    def reboot(self, dxl_id: int) -> None:
        """Clear a hardware alarm (the servo restarts with torque off)."""

        def go() -> None:
            assert self.bus is not None
            self.bus.ph.reboot(self.bus.port, dxl_id)
            time.sleep(0.05)
            self.bus.port.clearPort()
            self._hw.pop(dxl_id, None)

        self._job(go)

    def run_on_bus(self, fn: Callable[[], Any], timeout: float = 2.0) -> None:
        """Run ``fn`` on the bus thread and wait (tests, tools)."""
        ev = threading.Event()
        self._job(fn, ev)
        if not ev.wait(timeout):
            raise BackendError("bus thread did not answer")

    def stats(self) -> dict[str, float]:
        """Measured cycle rate (Hz) and median CPU per cycle (us) of the bus thread."""
        ct = sorted(self._cycle_times)
        cpu = sorted(self._cpu)
        return {
            "cycle_hz": self._rate(),
            "cycle_ms_median": ct[len(ct) // 2] * 1e3 if ct else math.nan,
            "cpu_us_median": cpu[len(cpu) // 2] * 1e6 if cpu else math.nan,
            "cycles": float(self._cycles),
        }

    # --- bus thread ---------------------------------------------------------------------------
    def _job(self, fn: Callable[[], Any], ev: threading.Event | None = None) -> None:
        self._jobs.append((fn, ev))
        self._wake.set()

    def _for_all(self, addr: int, size: int, value: int) -> None:
        assert self.bus is not None
        for i in self.ids:
            try:
                self.bus.write(i, addr, size, value)
            except ServoFault as exc:
                self._note(str(exc))

    def _apply_torque(self, on: bool) -> None:
        assert self.bus is not None
        if on and self._state is not None:
            # Hold the present position first: torque on must not jump to an old goal.
            raw = self.cal.ticks_of(self._state.theta)
            lo, hi = self._tick_lo, self._tick_hi
            ticks = (
                min(max(raw[0], lo[0]), hi[0]),
                min(max(raw[1], lo[1]), hi[1]),
                min(max(raw[2], lo[2]), hi[2]),
            )
            self._goal = ticks
            self._sync_write(ticks)
        self._for_all(ADDR_TORQUE_ENABLE, 1, 1 if on else 0)
        self._torque = on

    def _note(self, text: str) -> None:
        if not self.errors or self.errors[-1] != text:
            self.errors.append(text)
            log.warning(text)

    def _rate(self) -> float:
        ct = self._cycle_times
        if len(ct) < 2:
            return 0.0
        mean = sum(ct) / len(ct)
        return 1.0 / mean if mean > 0 else 0.0

    def _run(self) -> None:
        period = 1.0 / self.uri.rate_hz
        last = time.perf_counter()
        while not self._stop.is_set():
            self._wake.wait(period)
            self._wake.clear()
            if self._stop.is_set():
                break
            while self._jobs:
                fn, ev = self._jobs.popleft()
                try:
                    fn()
                except Exception as exc:
                    self._note(f"bus job failed: {exc}")
                if ev is not None:
                    ev.set()
            c0 = time.thread_time()
            try:
                self._cycle()
            except Exception as exc:  # the bus thread must survive anything the port throws
                self._note(f"bus cycle failed: {exc}")
            now = time.perf_counter()
            self._cpu.append(time.thread_time() - c0)
            self._cycle_times.append(now - last)
            last = now
            self._cycles += 1

    def _sync_write(self, ticks: tuple[int, int, int]) -> None:
        assert self.bus is not None
        b = self.bus
        param: list[int] = []
        for i, t in zip(self.ids, ticks, strict=True):
            param += [i, t & 0xFF, (t >> 8) & 0xFF, (t >> 16) & 0xFF, (t >> 24) & 0xFF]
        # One packet for the three goals (what GroupSyncWrite sends, without its short-data pitfall).
        b.ph.syncWriteTxOnly(b.port, ADDR_GOAL_POSITION, 4, param, len(param))

    def _read_block(self, bus: Bus) -> list[tuple[int, int, int]] | None:
        """One sync read of current/velocity/position. None when any servo failed to answer;
        servo alarms (status flag 0x80) are checked and recorded."""
        res = bus.ph.syncReadTx(bus.port, ADDR_PRESENT_CURRENT, READ_BLOCK, list(self.ids), 3, False)
        if res != bus.sdk.COMM_SUCCESS:
            self._note(f"sync read not sent: {bus.ph.getTxRxResult(res)}")
            return None
        out: list[tuple[int, int, int]] = []
        alerts = []
        for i in self.ids:
            bus.wait_readable()
            data, res, err = bus.ph.readRx(bus.port, i, READ_BLOCK)
            if res != bus.sdk.COMM_SUCCESS or len(data) < READ_BLOCK:
                bus.flush_stale()
                self._note(f"servo {i}: {bus.ph.getTxRxResult(res)}")
                return None
            if err & 0x80:
                alerts.append(i)
            cur = _s16(data[0] | data[1] << 8)
            vel = _s32(data[2] | data[3] << 8 | data[4] << 16 | data[5] << 24)
            pos = _s32(data[6] | data[7] << 8 | data[8] << 16 | data[9] << 24)
            out.append((cur, vel, pos))
        for i in self.ids:
            if i not in alerts:
                self._hw.pop(i, None)
        for i in alerts:
            if self._hw.get(i, "hardware error") != "hardware error":
                continue  # already decoded; the flag stays until the servo is rebooted
            try:
                bits, _ = bus.read(i, ADDR_HW_ERROR, 1, tries=1)
                self._hw[i] = decode_hardware_error(bits) or "hardware error"
            except ServoFault:
                self._hw[i] = "hardware error"  # read again next cycle
        return out

    def _cycle(self) -> None:
        b = self.bus
        assert b is not None
        b.port.clearPort()  # a late reply from an earlier cycle must not be read as this one's
        goal = self._goal
        if goal is not None and self._torque:
            self._sync_write(goal)
        now = time.monotonic()
        block = self._read_block(b)
        if block is None:
            self._fail_since = self._fail_since or now
            # One lost reply is noise on a real bus; a fault is one that lasts (fault_after_s).
            if now - self._fail_since >= self.fault_after_s and now >= self._next_locate:
                self._locate(b)
                self._next_locate = now + 0.2
            self._publish(None, now)
            return
        self._fail_since = None
        self._faults.clear()
        if self._cycles % 50 == 0:  # 2 Hz at 100 Hz: the temperature of one servo
            k = (self._cycles // 50) % 3
            try:
                t, _ = b.read(self.ids[k], ADDR_PRESENT_TEMPERATURE, 1)
                self._temps[k] = float(t)
            except ServoFault:
                pass
        self._publish(block, now)

    def _locate(self, b: Bus) -> None:
        """Sync reads keep failing: ping each servo to tell a missing one from a slow bus."""
        silent = [i for i in self.ids if b.ping(i) is None]
        for i in self.ids:
            # One missing servo fails the read for all: the others answer pings and are fine.
            self._faults[i] = ("missing" if i in silent else "") if silent else "timeout"

    def _publish(self, block: list[tuple[int, int, int]] | None, t: float) -> None:
        status = []
        for i, temp in zip(self.ids, self._temps, strict=True):
            fault = self._hw.get(i) or self._faults.get(i, "")
            if block is None and not self._faults and self._fail_since is not None:
                if t - self._fail_since >= self.fault_after_s:
                    fault = fault or "timeout"
            status.append(ServoStatus(ok=not fault, fault=fault, temperature_C=temp))
        prev = self._state
        if block is None:
            if prev is None:
                raise ServoFault(self.ids[0], "timeout", "no state yet")
            self._state = prev._replace(servos=tuple(status), cycle_hz=self._rate())
            return
        d, kt = self.cal.direction, self.kt
        ticks = [block[k][2] for k in range(3)]
        theta = self.cal.theta_of(ticks)
        vel = tuple(d[k] * block[k][1] * VEL_UNIT_RAD_S for k in range(3))
        tau = tuple(d[k] * block[k][0] * 1e-3 * kt for k in range(3))
        self._state = ArmState(t, theta, vel, tau, self._torque, tuple(status), self._rate())  # type: ignore[arg-type]


def arm_setup(
    device: str,
    ids: tuple[int, ...] = (1, 2, 3),
    *,
    baud: int = 1_000_000,
    return_delay: int = 0,
    scan: tuple[int, ...] = (57600, 1_000_000, 115200, 9600, 2_000_000, 3_000_000, 4_000_000),
    out: Callable[[str], None] = print,
    latency_ms: float = 1.0,
) -> dict[int, dict[str, int]]:
    """One-time servo setup (torque off): find each ID at any baud rate in ``scan``, write Return
    Delay Time and Baud Rate, then verify at the new rate. Returns what each servo reports.
    ``latency_ms`` is the SDK's timeout allowance, as the URI option of the same name; each ping is
    tried three times, so one lost reply does not make a servo missing."""
    if baud not in BAUD_REGISTER:
        raise InvalidInputError(f"baud {baud} is not an XL-330 rate")
    if not 0 <= return_delay <= 254:
        raise InvalidInputError("return delay must be 0..254 (2 us units)")
    found: dict[int, int] = {}
    bus = Bus(device, scan[0], latency_ms)
    try:
        for b in scan:
            if len(found) == len(ids):
                break
            if not bus.port.setBaudRate(b):
                continue
            for i in ids:
                if i in found:
                    continue
                model = bus.ping(i, tries=3)
                if model is not None:
                    found[i] = b
                    out(f"servo {i}: {MODELS.get(model, f'model {model}')} at {b} baud")
                    bus.write(i, ADDR_TORQUE_ENABLE, 1, 0)
                    bus.write(i, ADDR_RETURN_DELAY, 1, return_delay)
                    if b != baud:
                        # The status packet comes back at the old rate; the servo switches after it.
                        # Not retried: if the status is lost the servo may have switched already,
                        # so a retry at the old rate goes unheard. The check at the new rate decides.
                        try:
                            bus.write(i, ADDR_BAUD, 1, BAUD_REGISTER[baud], tries=1)
                        except ServoFault as exc:
                            if exc.kind != "timeout":
                                raise
                            out(f"servo {i}: no status after the baud rate write; checking at {baud} baud")
        missing = [i for i in ids if i not in found]
        if missing:
            raise ServoFault(missing[0], "missing", f"no answer at any of {list(scan)} baud")
        bus.port.setBaudRate(baud)
        report: dict[int, dict[str, int]] = {}
        for i in ids:
            model = bus.ping(i, tries=3)
            if model is None:
                raise ServoFault(i, "setup", f"no answer at {baud} baud after setup")
            rdt, _ = bus.read(i, ADDR_RETURN_DELAY, 1)
            pos, _ = bus.read(i, 132, 4)
            report[i] = {"model": model, "baud": baud, "return_delay": rdt, "position_ticks": _s32(pos)}
            out(f"servo {i}: ok at {baud} baud, return delay {2 * rdt} us, position {_s32(pos)} ticks")
        return report
    finally:
        bus.close()
