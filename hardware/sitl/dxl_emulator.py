"""Emulated Dynamixel XL-330 servos speaking Protocol 2.0 on a pseudo-terminal.

The unmodified dynamixel-sdk (and so the pliant driver) opens the pty's slave side like a USB
serial adapter; this module serves the master side from one thread:

* Protocol 2.0 framing with CRC-16 and byte stuffing (:mod:`pliant.hardware.sitl.protocol2`); PING, READ,
  WRITE, REG_WRITE/ACTION, REBOOT, SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE. Broadcast pings
  and sync/bulk reads answer in ID order, each servo after the previous one's status packet, as on a
  real bus: when one servo is silent, the ones after it are too.
* The XL-330-M288-T control table subset the driver uses (EEPROM and RAM, read-only items, value
  ranges, EEPROM locked while torque is on), with the e-manual's error codes (range 0x04, length
  0x05, access 0x07, instruction 0x02, CRC 0x03) and the hardware alert flag 0x80.
* Status Return Level and Return Delay Time; a servo whose Baud Rate register does not match the
  baud rate the host set on the port (read from the pty's termios) does not answer, as at a wrong
  baud rate.
* Optional wire timing: each byte takes 10 bits at ``wire_baud`` (1 Mbps), the bus is half duplex,
  and each status packet waits its servo's Return Delay Time (2 us per unit). Without it replies are
  immediate.
* Fault injection: late replies (after the host's timeout: the stale-reply pitfall), a missing
  servo, and hardware alarms (overload, overheating, voltage; the alarm turns torque off as the
  servo's default Shutdown setting does).

The servos' motion comes from a :class:`Plant`: :class:`SimPlant` ties them to the simulator's arm
(SITL), :class:`IdealPlant` is a standalone rate-limited servo (benchmarks, protocol tests).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import termios
import threading
import time
import tty
from collections import Counter
from dataclasses import dataclass
from typing import Any, Protocol

from pliant.hardware.sitl import protocol2 as p2

log = logging.getLogger("pliant.sitl.dxl")

XL330_MODEL = 1200
XL330_FIRMWARE = 46

# Baud Rate register -> bit/s (XL-330 e-manual).
BAUD_OF_REGISTER = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000}
_TERMIOS_BAUD = {getattr(termios, f"B{b}"): b for b in BAUD_OF_REGISTER.values() if hasattr(termios, f"B{b}")}


@dataclass(frozen=True)
class Item:
    """One control-table item: address, size (bytes), writable, EEPROM, default, range, signed."""

    addr: int
    size: int
    name: str
    rw: bool
    eeprom: bool
    default: int
    lo: int = 0
    hi: int = 0
    signed: bool = False


def _xl330_table() -> dict[int, Item]:
    I = Item  # noqa: N806
    items = [
        I(0, 2, "model_number", False, True, XL330_MODEL),
        I(2, 4, "model_information", False, True, 0),
        I(6, 1, "firmware_version", False, True, XL330_FIRMWARE),
        I(7, 1, "id", True, True, 1, 0, 252),
        I(8, 1, "baud_rate", True, True, 1, 0, 6),
        I(9, 1, "return_delay_time", True, True, 250, 0, 254),
        I(10, 1, "drive_mode", True, True, 0, 0, 13),
        I(11, 1, "operating_mode", True, True, 3, 0, 16),
        I(12, 1, "secondary_id", True, True, 255, 0, 255),
        I(13, 1, "protocol_type", True, True, 2, 1, 2),
        I(20, 4, "homing_offset", True, True, 0, -1044479, 1044479, True),
        I(24, 4, "moving_threshold", True, True, 10, 0, 1023),
        I(31, 1, "temperature_limit", True, True, 70, 0, 100),
        I(32, 2, "max_voltage_limit", True, True, 70, 31, 70),
        I(34, 2, "min_voltage_limit", True, True, 35, 31, 70),
        I(36, 2, "pwm_limit", True, True, 885, 0, 885),
        I(38, 2, "current_limit", True, True, 1750, 0, 1750),
        I(44, 4, "velocity_limit", True, True, 445, 0, 2047),
        I(48, 4, "max_position_limit", True, True, 4095, 0, 4095),
        I(52, 4, "min_position_limit", True, True, 0, 0, 4095),
        I(60, 1, "startup_configuration", True, True, 0, 0, 3),
        I(62, 1, "pwm_slope", True, True, 140, 1, 255),
        I(63, 1, "shutdown", True, True, 53, 0, 255),
        I(64, 1, "torque_enable", True, False, 0, 0, 1),
        I(65, 1, "led", True, False, 0, 0, 1),
        I(68, 1, "status_return_level", True, False, 2, 0, 2),
        I(69, 1, "registered_instruction", False, False, 0),
        I(70, 1, "hardware_error_status", False, False, 0),
        I(76, 2, "velocity_i_gain", True, False, 1600, 0, 16383),
        I(78, 2, "velocity_p_gain", True, False, 180, 0, 16383),
        I(80, 2, "position_d_gain", True, False, 0, 0, 16383),
        I(82, 2, "position_i_gain", True, False, 0, 0, 16383),
        I(84, 2, "position_p_gain", True, False, 400, 0, 16383),
        I(98, 1, "bus_watchdog", True, False, 0, 0, 127),
        I(100, 2, "goal_pwm", True, False, 885, -885, 885, True),
        I(102, 2, "goal_current", True, False, 1750, -1750, 1750, True),
        I(104, 4, "goal_velocity", True, False, 0, -445, 445, True),
        I(108, 4, "profile_acceleration", True, False, 0, 0, 32767),
        I(112, 4, "profile_velocity", True, False, 0, 0, 32767),
        I(116, 4, "goal_position", True, False, 2048, -1048575, 1048575, True),
        I(120, 2, "realtime_tick", False, False, 0),
        I(122, 1, "moving", False, False, 0),
        I(123, 1, "moving_status", False, False, 0),
        I(124, 2, "present_pwm", False, False, 0, signed=True),
        I(126, 2, "present_current", False, False, 0, signed=True),
        I(128, 4, "present_velocity", False, False, 0, signed=True),
        I(132, 4, "present_position", False, False, 0, signed=True),
        I(144, 2, "present_input_voltage", False, False, 50),
        I(146, 1, "present_temperature", False, False, 28),
    ]
    return {i.addr: i for i in items}


XL330_TABLE = _xl330_table()
ADDR = {i.name: i.addr for i in XL330_TABLE.values()}

# Hardware Error Status bits (e-manual).
HW_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_OVERLOAD = 0x20
ALARM_BITS = {"voltage": HW_VOLTAGE, "overheating": HW_OVERHEATING, "overload": HW_OVERLOAD}


class Plant(Protocol):
    """The physics behind the servos, indexed 0..n-1 in bus order."""

    def set_goal(self, i: int, ticks: int) -> None: ...
    def set_torque(self, i: int, on: bool) -> None: ...
    def set_pwm_limit(self, i: int, fraction: float) -> None: ...
    def present(self, i: int) -> tuple[int, int, int]:
        """(position ticks, velocity in 0.229 rpm, current in mA), all signed."""
        ...


TICK_RAD = 2.0 * math.pi / 4096.0
VEL_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0


class IdealPlant:
    """Servos that move to their goal at ``rate_rad_s`` (wall clock), no load."""

    def __init__(self, n: int = 3, rate_rad_s: float = 10.8, start_ticks: int | list[int] = 2048) -> None:
        start = [start_ticks] * n if isinstance(start_ticks, int) else list(start_ticks)
        self.pos = [float(t) for t in start]
        self.goal = [float(t) for t in start]
        self.torque = [False] * n
        self.frac = [1.0] * n
        self.rate = rate_rad_s / TICK_RAD
        self._t = time.monotonic()
        self._vel = [0.0] * n

    def _advance(self) -> None:
        now = time.monotonic()
        dt = now - self._t
        self._t = now
        for i in range(len(self.pos)):
            if not self.torque[i]:
                self._vel[i] = 0.0
                continue
            step = self.rate * self.frac[i] * dt
            d = max(-step, min(step, self.goal[i] - self.pos[i]))
            self.pos[i] += d
            self._vel[i] = d / dt if dt > 0 else 0.0

    def set_goal(self, i: int, ticks: int) -> None:
        self._advance()
        self.goal[i] = float(ticks)

    def set_torque(self, i: int, on: bool) -> None:
        self._advance()
        self.torque[i] = on

    def set_pwm_limit(self, i: int, fraction: float) -> None:
        self.frac[i] = min(max(fraction, 0.0), 1.0)

    def present(self, i: int) -> tuple[int, int, int]:
        self._advance()
        vel = round(self._vel[i] * TICK_RAD / VEL_UNIT_RAD_S)
        return round(self.pos[i]), vel, 0


class SimPlant:
    """The simulator's arm as three servos: goals become hip-angle targets through the servo
    calibration of the parameter file (``arm_servo.zero_ticks``, ``direction``); present position,
    velocity and current come from the simulated servo angles and the torques they hold."""

    def __init__(self, sim: Any, lock: threading.Lock, params: Any) -> None:
        from pliant.hardware.dynamixel import Calibration

        self.sim = sim
        self.lock = lock
        self.cal = Calibration.from_params(params.arm_servo)
        self.kt = params.arm_servo.torque_per_amp
        self.goal = list(self.cal.ticks_of(sim.theta))
        self._last_theta = tuple(sim.theta)
        self._last_t = sim.t
        self._vel = [0.0, 0.0, 0.0]
        self.torque = [bool(sim.torque_enabled)] * 3

    def set_goal(self, i: int, ticks: int) -> None:
        self.goal[i] = ticks
        theta = self.cal.theta_of(self.goal)
        with self.lock:
            self.sim.command_arm(theta)

    def set_torque(self, i: int, on: bool) -> None:
        self.torque[i] = on
        with self.lock:
            # The simulated arm has one torque switch: on only when every servo is on.
            self.sim.torque_enabled = all(self.torque)

    def set_pwm_limit(self, i: int, fraction: float) -> None:
        with self.lock:
            self.sim.servo_speed_fraction = min(max(fraction, 0.0), 1.0)

    def present(self, i: int) -> tuple[int, int, int]:
        with self.lock:
            theta = tuple(self.sim.theta)
            t = self.sim.t
            tau = self.sim.servo_torques()
        if t > self._last_t:
            self._vel = [(a - b) / (t - self._last_t) for a, b in zip(theta, self._last_theta, strict=True)]
            self._last_theta, self._last_t = theta, t
        ticks = self.cal.ticks_of(theta)
        d = self.cal.direction[i]
        vel = round(d * self._vel[i] / VEL_UNIT_RAD_S)
        cur = round(d * tau[i] / self.kt * 1000.0)
        return ticks[i], vel, cur


class EmulatedServo:
    """One servo's control table and protocol-level behaviour."""

    def __init__(
        self,
        dxl_id: int,
        index: int,
        plant: Plant,
        *,
        model: int = XL330_MODEL,
        firmware: int = XL330_FIRMWARE,
        baud_register: int = 3,
        return_delay: int = 0,
        table: dict[int, Item] | None = None,
    ) -> None:
        self.table = table or XL330_TABLE
        self.index = index
        self.plant = plant
        self.mem = bytearray(256)
        for it in self.table.values():
            self._put(it, it.default)
        self._put(self.table[0], model)
        self._put(self.table[6], firmware)
        self._put(self.table[7], dxl_id)
        self._put(self.table[8], baud_register)
        self._put(self.table[9], return_delay)
        self.registered: tuple[int, bytes] | None = None
        # Fault injection.
        self.missing = False
        self.late_s = 0.0  # answer this much later than normal (after the host's timeout)
        self.late_count = 0  # how many replies are late (0 = all while late_s > 0)

    # --- memory -----------------------------------------------------------------------------
    def _put(self, it: Item, value: int) -> None:
        self.mem[it.addr : it.addr + it.size] = int(value).to_bytes(
            it.size, "little", signed=it.signed and value < 0
        )

    def get(self, name: str) -> int:
        it = self.table[ADDR[name]] if name in ADDR else None
        if it is None:
            raise KeyError(name)
        return int.from_bytes(self.mem[it.addr : it.addr + it.size], "little", signed=it.signed)

    @property
    def dxl_id(self) -> int:
        return self.mem[7]

    @property
    def baud_bps(self) -> int:
        return BAUD_OF_REGISTER.get(self.mem[8], 57600)

    @property
    def return_delay_s(self) -> float:
        return self.mem[9] * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.mem[68]

    @property
    def torque_on(self) -> bool:
        return self.mem[64] == 1

    def alarm(self, kind: str) -> None:
        """A hardware alarm (``overload``, ``overheating``, ``voltage``): sets Hardware Error Status,
        flags every status packet with 0x80, and turns torque off (the default Shutdown bits)."""
        bit = ALARM_BITS[kind]
        self.mem[70] |= bit
        if self.mem[63] & bit:
            self.mem[64] = 0
            self.plant.set_torque(self.index, False)

    def reboot(self) -> None:
        self.mem[70] = 0
        self.mem[64] = 0
        self.plant.set_torque(self.index, False)

    @property
    def error_flag(self) -> int:
        return p2.ERR_ALERT if self.mem[70] else 0

    def _refresh(self) -> None:
        pos, vel, cur = self.plant.present(self.index)
        self._put(self.table[132], pos)
        self._put(self.table[128], vel)
        self._put(self.table[126], cur)
        goal = self.get("goal_position")
        self.mem[122] = 1 if abs(goal - pos) > 2 and self.torque_on else 0
        self._put(self.table[120], int(time.monotonic() * 1000) % 32768)

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if length < 1 or addr + length > len(self.mem):
            return p2.ERR_DATA_LENGTH, b""
        if addr <= 132 + 3 and addr + length > 120:
            self._refresh()
        return self.error_flag, bytes(self.mem[addr : addr + length])

    def write(self, addr: int, data: bytes) -> int:
        """Write whole items; returns the status error byte."""
        end = addr + len(data)
        pos = addr
        updates: list[tuple[Item, int]] = []
        while pos < end:
            it = self.table.get(pos)
            if it is None:
                return p2.ERR_ACCESS
            if pos + it.size > end:
                return p2.ERR_DATA_LENGTH
            if not it.rw:
                return p2.ERR_ACCESS
            if it.eeprom and self.torque_on:
                return p2.ERR_ACCESS
            v = int.from_bytes(data[pos - addr : pos - addr + it.size], "little", signed=it.signed)
            lo, hi = it.lo, it.hi
            if it.name == "goal_position" and self.mem[11] == 3:  # position mode: within the limits
                lo, hi = self.get("min_position_limit"), self.get("max_position_limit")
            if it.name == "goal_pwm":
                lim = self.get("pwm_limit")
                lo, hi = -lim, lim
            if not lo <= v <= hi:
                return p2.ERR_DATA_LIMIT if it.name in ("goal_position", "goal_pwm") else p2.ERR_DATA_RANGE
            if it.name == "operating_mode" and v not in (0, 1, 3, 4, 5, 16):
                return p2.ERR_DATA_RANGE
            updates.append((it, v))
            pos += it.size
        for it, v in updates:
            if it.name == "torque_enable" and v == 1 and self.mem[70]:
                continue  # a servo in alarm keeps torque off until rebooted
            self._put(it, v)
            if it.name == "torque_enable":
                if v == 1:  # torque on holds the present position unless a goal follows
                    self.plant.set_torque(self.index, True)
                else:
                    self.plant.set_torque(self.index, False)
            elif it.name == "goal_position":
                self.plant.set_goal(self.index, v)
            elif it.name == "goal_pwm":
                self.plant.set_pwm_limit(self.index, abs(v) / max(self.get("pwm_limit"), 1))
        return self.error_flag


class DxlBus:
    """A Protocol 2.0 bus of emulated servos on a pseudo-terminal, served by one thread.

    ``wire_timing`` models 1 Mbps (``wire_baud``) half-duplex transfer and Return Delay Time;
    ``check_baud`` ignores the host when its port baud rate differs from a servo's register."""

    def __init__(
        self,
        servos: list[EmulatedServo],
        *,
        wire_timing: bool = False,
        wire_baud: int = 1_000_000,
        check_baud: bool = True,
    ) -> None:
        self.servos = {s.dxl_id: s for s in servos}
        self.order = list(servos)
        self.wire_timing = wire_timing
        self.byte_s = 10.0 / wire_baud
        self.check_baud = check_baud
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.path = os.ttyname(self._slave)
        self._parser = p2.StreamParser()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus_free = 0.0
        self.packets = 0
        self.instructions: Counter[int] = Counter()  # packets received, by instruction (-1: bad CRC)

    @classmethod
    def xl330s(
        cls,
        plant: Plant,
        ids: tuple[int, ...] = (1, 2, 3),
        *,
        baud_register: int = 3,
        return_delay: int = 0,
        **kw: Any,
    ) -> DxlBus:
        servos = [
            EmulatedServo(i, k, plant, baud_register=baud_register, return_delay=return_delay)
            for k, i in enumerate(ids)
        ]
        return cls(servos, **kw)

    def uri(self, baud: int = 1_000_000, latency_ms: float = 16.0, fault_ms: float = 500.0) -> str:
        """The driver URI for this bus, with wider timing margins than a real bus needs: the emulator
        is a user-space process on a shared machine and stalls for tens of ms when the machine is
        busy (a browser rendering WebGL in software), where a real servo answers within its Return
        Delay Time. ``latency_ms`` 16 (the SDK's default: a 34 ms timeout) and ``fault_ms`` 500."""
        ids = ",".join(str(s.dxl_id) for s in self.order)
        return (
            f"dynamixel://{self.path}?baud={baud}&ids={ids}&latency_ms={latency_ms:g}&fault_ms={fault_ms:g}"
        )

    def servo(self, dxl_id: int) -> EmulatedServo:
        return self.servos[dxl_id]

    # --- thread -------------------------------------------------------------------------------
    def start(self) -> DxlBus:
        # Servos answer within a millisecond; with Python's default 5 ms thread switch interval the
        # emulator could wait that long for a busy thread of its process (an SDK read busy-waits) to
        # let go of the interpreter, longer than a host's timeout.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0002))
        self._thread = threading.Thread(target=self._run, name="pliant-dxl-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._master < 0:
            return  # stopped already: these numbers may belong to other files by now
        self._stop.set()
        try:
            os.write(self._slave, b"\x00")  # wake the reader
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(1.0)
        fds, self._master, self._slave = (self._master, self._slave), -1, -1
        for fd in fds:
            os.close(fd)

    def __enter__(self) -> DxlBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _host_baud(self) -> int | None:
        try:
            return _TERMIOS_BAUD.get(termios.tcgetattr(self._master)[4])
        except termios.error:
            return None

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = os.read(self._master, 4096)
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.001)
                continue
            t_rx = time.perf_counter()
            if self._stop.is_set():
                return
            for pkt in self._parser.feed(data):
                try:
                    self._handle(pkt, t_rx)
                except Exception:  # the emulator must not die on a strange packet
                    log.exception("emulator failed on %s", pkt.raw.hex(" "))

    # --- protocol -----------------------------------------------------------------------------
    def _wait_until(self, t: float) -> None:
        while True:
            d = t - time.perf_counter()
            if d <= 0:
                return
            if d > 0.0004:
                time.sleep(d - 0.0003)

    def _send(self, replies: list[tuple[EmulatedServo, bytes]], t_rx: float, instr_len: int) -> None:
        """Send status packets in order, with wire timing and each servo's Return Delay Time."""
        if self.wire_timing:
            t = max(t_rx, self._bus_free) + instr_len * self.byte_s
        else:
            t = time.perf_counter()
        for s, pkt in replies:
            if self.wire_timing:
                t += s.return_delay_s + len(pkt) * self.byte_s
                self._wait_until(t)
            if s.late_s > 0.0:
                self._wait_until(time.perf_counter() + s.late_s)
                if s.late_count > 0:
                    s.late_count -= 1
                    if s.late_count == 0:
                        s.late_s = 0.0
            os.write(self._master, pkt)
        self._bus_free = max(t, time.perf_counter()) if self.wire_timing else 0.0

    def _occupy(self, t_rx: float, instr_len: int) -> None:
        """An instruction without replies still holds the bus while it is on the wire."""
        if self.wire_timing:
            self._bus_free = max(t_rx, self._bus_free) + instr_len * self.byte_s

    def _answering(self, s: EmulatedServo | None, host_baud: int | None) -> bool:
        if s is None or s.missing:
            return False
        return not (self.check_baud and host_baud is not None and host_baud != s.baud_bps)

    def _handle(self, pkt: p2.Packet, t_rx: float) -> None:
        self.packets += 1
        self.instructions[pkt.instruction] += 1
        host_baud = self._host_baud()
        n = len(pkt.raw)
        if pkt.instruction == -1:
            s = self.servos.get(pkt.dxl_id)
            if self._answering(s, host_baud) and s is not None:
                self._send([(s, p2.status(s.dxl_id, p2.ERR_CRC | s.error_flag))], t_rx, n)
            return
        inst, prm = pkt.instruction, pkt.params
        if pkt.dxl_id == p2.BROADCAST_ID:
            self._broadcast(inst, prm, t_rx, n, host_baud)
            return
        s = self.servos.get(pkt.dxl_id)
        if not self._answering(s, host_baud):
            self._occupy(t_rx, n)
            return
        assert s is not None
        reply = self._unicast(s, inst, prm)
        if reply is None:
            self._occupy(t_rx, n)
        else:
            self._send([(s, reply)], t_rx, n)

    def _unicast(self, s: EmulatedServo, inst: int, prm: bytes) -> bytes | None:
        i = s.dxl_id
        srl = s.status_return_level
        if inst == p2.PING:
            return p2.status(i, s.error_flag, s.mem[0:2] + s.mem[6:7])
        if inst == p2.READ:
            if len(prm) != 4:
                return p2.status(i, p2.ERR_DATA_LENGTH | s.error_flag) if srl >= 1 else None
            addr, length = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            err, data = s.read(addr, length)
            return p2.status(i, err, data) if srl >= 1 else None
        if inst == p2.WRITE:
            if len(prm) < 3:
                err = p2.ERR_DATA_LENGTH | s.error_flag
            else:
                err = s.write(prm[0] | prm[1] << 8, prm[2:])
            return p2.status(i, err) if srl >= 2 else None
        if inst == p2.REG_WRITE:
            if len(prm) < 3:
                err = p2.ERR_DATA_LENGTH
            else:
                s.registered = (prm[0] | prm[1] << 8, bytes(prm[2:]))
                s.mem[69] = 1
                err = 0
            return p2.status(i, err | s.error_flag) if srl >= 2 else None
        if inst == p2.ACTION:
            err = self._action(s)
            return p2.status(i, err) if srl >= 2 else None
        if inst == p2.REBOOT:
            s.reboot()
            return p2.status(i, 0) if srl >= 2 else None
        return p2.status(i, p2.ERR_INSTRUCTION | s.error_flag)

    @staticmethod
    def _action(s: EmulatedServo) -> int:
        if s.registered is None:
            return p2.ERR_RESULT_FAIL | s.error_flag
        addr, data = s.registered
        s.registered = None
        s.mem[69] = 0
        return s.write(addr, data)

    def _chain(self, ids: list[int], host_baud: int | None) -> list[EmulatedServo]:
        """Servos that answer a chained (sync/bulk) read: in order, until the first silent one."""
        out = []
        for i in ids:
            s = self.servos.get(i)
            if not self._answering(s, host_baud):
                break
            assert s is not None
            out.append(s)
        return out

    def _broadcast(self, inst: int, prm: bytes, t_rx: float, n: int, host_baud: int | None) -> None:
        if inst == p2.PING:
            order = sorted(self.servos)
            self._send(
                [
                    (s, p2.status(s.dxl_id, s.error_flag, s.mem[0:2] + s.mem[6:7]))
                    for s in self._chain(order, host_baud)
                ],
                t_rx,
                n,
            )
            return
        if inst == p2.SYNC_READ and len(prm) >= 5:
            addr, length = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            replies = []
            for s in self._chain(list(prm[4:]), host_baud):
                err, data = s.read(addr, length)
                replies.append((s, p2.status(s.dxl_id, err, data)))
            self._send(replies, t_rx, n) if replies else self._occupy(t_rx, n)
            return
        if inst == p2.BULK_READ and len(prm) >= 5 and len(prm) % 5 == 0:
            reqs = [
                (prm[k], prm[k + 1] | prm[k + 2] << 8, prm[k + 3] | prm[k + 4] << 8)
                for k in range(0, len(prm), 5)
            ]
            chain = self._chain([r[0] for r in reqs], host_baud)
            replies = []
            for s, (_, addr, length) in zip(chain, reqs, strict=False):
                err, data = s.read(addr, length)
                replies.append((s, p2.status(s.dxl_id, err, data)))
            self._send(replies, t_rx, n) if replies else self._occupy(t_rx, n)
            return
        self._occupy(t_rx, n)
        if inst == p2.SYNC_WRITE and len(prm) >= 4:
            addr, length = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            body = prm[4:]
            if length < 1 or len(body) % (length + 1):
                return  # malformed: a real servo ignores it
            for k in range(0, len(body), length + 1):
                target = self.servos.get(body[k])
                if self._answering(target, host_baud) and target is not None:
                    target.write(addr, body[k + 1 : k + 1 + length])
        elif inst == p2.BULK_WRITE:
            k = 0
            while k + 5 <= len(prm):
                i, addr, length = prm[k], prm[k + 1] | prm[k + 2] << 8, prm[k + 3] | prm[k + 4] << 8
                target = self.servos.get(i)
                if self._answering(target, host_baud) and target is not None:
                    target.write(addr, prm[k + 5 : k + 5 + length])
                k += 5 + length
        elif inst == p2.WRITE and len(prm) >= 3:
            for s in self.order:
                if self._answering(s, host_baud):
                    s.write(prm[0] | prm[1] << 8, prm[2:])
        elif inst == p2.ACTION:
            for s in self.order:
                if self._answering(s, host_baud):
                    self._action(s)
        # other broadcast instructions: no status, nothing to do


def main(argv: list[str] | None = None) -> int:
    """``python -m hardware.sitl.dxl_emulator``: three idle XL-330s on a pty (benchmarks, bench tests
    without the simulator). Prints the driver URI, serves until stdin closes."""
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--wire-timing", action="store_true", help="model 1 Mbps and Return Delay Time")
    ap.add_argument("--return-delay", type=int, default=0, help="Return Delay Time, 2 us units")
    args = ap.parse_args(argv)
    sys.setswitchinterval(0.0002)
    with DxlBus.xl330s(IdealPlant(), return_delay=args.return_delay, wire_timing=args.wire_timing) as bus:
        print(bus.uri(), flush=True)
        sys.stdin.read()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
