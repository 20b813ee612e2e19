"""The arm driver and the unmodified dynamixel-sdk against the Protocol 2.0 servo emulator on a pty,
and the emulator against the e-manual's example packets.

No test here measures time: each waits (with a deadline far above what a quiet machine needs) for an
event that proves the bus has acted (a bus cycle, a packet counted by the emulator, a reply) and then
asserts values. The emulator is a thread of this process that stalls when the machine is busy, so
the driver gets the wide timing margins of ``DxlBus.uri()``. Bus rates and the wire model's cycle
times are in ``make bench`` (bench/drivers.py)."""

from __future__ import annotations

import math
import time

import pytest
import serial

from pliant.control.errors import InvalidInputError
from pliant.control.params import default_params
from pliant.hardware.backend import ServoFault
from pliant.hardware.dynamixel import (
    Calibration,
    DynamixelArm,
    arm_setup,
    decode_hardware_error,
    parse_arm_uri,
)
from pliant.hardware.sitl import protocol2 as p2
from pliant.hardware.sitl.dxl_emulator import DxlBus, EmulatedServo, IdealPlant
from tests.polling import wait_for as _wait_for
from tests.unit.test_dxl_protocol import EMANUAL

P = default_params()
CAL = Calibration.from_params(P.arm_servo)
# The emulator is a thread of this process, which shares two cores with everything else on a busy
# machine: a 102 ms timeout (a real servo answers in under a millisecond) and 3 s of failing reads
# before a fault. How fast a fault is noticed is not what these tests are about.
MARGINS = {"latency_ms": 50.0, "fault_ms": 3000.0}


def wait_for(pred, timeout=20.0, dt=0.005):  # noqa: ANN001, ANN201
    return _wait_for(pred, timeout, dt)


@pytest.fixture
def bus():
    plant = IdealPlant(start_ticks=[1500, 1600, 1700])
    b = DxlBus.xl330s(plant).start()
    yield b
    b.stop()


@pytest.fixture
def arm(bus):
    a = DynamixelArm(bus.uri(**MARGINS), P)
    yield a
    a.close()


def cycles_pass(arm: DynamixelArm, n: int) -> bool:
    """Wait until the bus thread has run ``n`` more cycles (each: goal write, state read)."""
    c0 = arm.stats()["cycles"]
    return wait_for(lambda: arm.stats()["cycles"] >= c0 + n)


def on_bus(arm: DynamixelArm, fn):  # noqa: ANN001, ANN201
    """``fn()`` run on the bus thread between two cycles (nothing in flight), and its value."""
    out = []
    arm.run_on_bus(lambda: out.append(fn()), timeout=30.0)
    return out[0]


# --- the emulator against the e-manual -------------------------------------------------------------


def test_emulator_answers_the_emanual_examples_byte_for_byte():
    plant = IdealPlant(n=2, start_ticks=[166, 2079])
    servos = [EmulatedServo(i, k, plant, model=1030, firmware=38) for k, i in enumerate((1, 2))]
    with DxlBus(servos) as b, serial.Serial(b.path, 1_000_000, timeout=0.3) as host:

        def ask(name: str, n_reply: int) -> str:
            host.reset_input_buffer()
            host.write(bytes.fromhex(EMANUAL[name]))
            return host.read(n_reply).hex(" ").upper()

        assert ask("ping", 14) == EMANUAL["ping_status"]
        assert ask("read_present_position", 15) == EMANUAL["read_status"]
        reply = ask("sync_read_1_2", 30)
        assert reply == EMANUAL["read_status"] + " " + EMANUAL["sync_read_status_2"]
        # Goal Position is RAM, but the example writes 512 with torque off: accepted.
        assert ask("write_goal_512", 11) == EMANUAL["write_status"]
        assert servos[0].get("goal_position") == 512
        host.timeout = 10.0  # a deadline only: every read below expects bytes
        host.write(bytes.fromhex(EMANUAL["sync_write_150_170"]))
        # Sync write has no status packet: the next bytes on the wire answer the ping sent after it.
        assert ask("ping", 14) == EMANUAL["ping_status"]
        assert servos[0].get("goal_position") == 150 and servos[1].get("goal_position") == 170


def test_emulator_errors_follow_the_emanual(bus, monkeypatch):
    import dynamixel_sdk as sdk

    # The SDK's timeout allowance (a module global): the MARGINS above, not its 16 ms default.
    monkeypatch.setattr(sdk.port_handler, "LATENCY_TIMER", MARGINS["latency_ms"])
    port = sdk.PortHandler(bus.path)
    port.openPort()
    port.setBaudRate(1_000_000)
    ph = sdk.PacketHandler(2.0)
    try:
        assert ph.write1ByteTxRx(port, 1, 64, 1) == (0, 0)  # torque on
        res, err = ph.write1ByteTxRx(port, 1, 11, 1)  # EEPROM with torque on
        assert res == 0 and err == 7  # access error
        assert ph.write4ByteTxRx(port, 1, 132, 5) == (0, 7)  # read-only: access error
        assert ph.write4ByteTxRx(port, 1, 116, 5000) == (0, 6)  # beyond the position limit: data limit
        assert ph.write2ByteTxRx(port, 1, 116, 5) == (0, 5)  # half an item: data length error
        model, res, err = ph.ping(port, 2)
        assert (model, res, err) == (1200, 0, 0)
        bus.servo(2).alarm("overload")
        model, res, err = ph.ping(port, 2)
        assert err & 0x80  # hardware alert flag on every status
        hw, res, _ = ph.read1ByteTxRx(port, 2, 70)
        assert decode_hardware_error(hw) == "overload"
    finally:
        port.closePort()


@pytest.mark.parametrize("rdt", [0, 250])
def test_wire_model_schedules_each_status_packet_after_wire_time_and_return_delay(rdt):
    """The wire model's schedule, not the wall clock: a sync read of three servos at 1 Mbps (10 us
    per byte) occupies the bus for the 17 B request, then each servo's Return Delay Time (2 us per
    unit) and its 15 B status packet, in ID order; half duplex, the next request waits for the
    last status packet. (How long a cycle really takes through the emulator: make bench.)"""
    plant = IdealPlant(start_ticks=[1100, 1200, 1300])
    b = DxlBus.xl330s(plant, return_delay=rdt, wire_timing=True)  # not started: fed by hand
    try:
        with serial.Serial(
            b.path, 1_000_000, timeout=10.0
        ) as host:  # the host's baud rate, as the SDK sets it
            leave: list[float] = []
            b._wait_until = leave.append  # type: ignore[method-assign]  record each departure time
            request = p2.build(p2.BROADCAST_ID, p2.SYNC_READ, bytes([132, 0, 4, 0, 1, 2, 3]))
            (pkt,) = p2.StreamParser().feed(request)
            t_rx = time.perf_counter() + 1e3  # ahead of the clock: the bus is free until then
            b._handle(pkt, t_rx)
            b._handle(pkt, t_rx)  # a second request arriving while the first's replies are on the wire
            byte, delay = 10e-6, rdt * 2e-6
            first = [t_rx + 17 * byte + k * (delay + 15 * byte) for k in (1, 2, 3)]
            second = [first[-1] + 17 * byte + k * (delay + 15 * byte) for k in (1, 2, 3)]
            assert len(request) == 17 and leave == pytest.approx(first + second, rel=0, abs=1e-9)
            replies = p2.StreamParser().feed(host.read(6 * 15))
            assert [(r.dxl_id, r.params[0]) for r in replies] == [(1, 0), (2, 0), (3, 0)] * 2
            assert [int.from_bytes(r.params[1:], "little") for r in replies[:3]] == [1100, 1200, 1300]
    finally:
        b.stop()


# --- the driver ---------------------------------------------------------------------------------


def test_uri_parsing_and_errors():
    u = parse_arm_uri("dynamixel:///dev/ttyUSB0?baud=1000000&ids=4,5,6")
    assert (u.device, u.baud, u.ids) == ("/dev/ttyUSB0", 1_000_000, (4, 5, 6))
    for bad in (
        "serial:///dev/ttyUSB0",
        "dynamixel://?ids=1,2,3",
        "dynamixel:///dev/x?baud=12345",
        "dynamixel:///dev/x?ids=1,1,2",
        "dynamixel:///dev/x?ids=1,2",
        "dynamixel:///dev/x?ids=a,b,c",
        "dynamixel:///dev/x?speed=3",
        "dynamixel:///dev/x?latency_ms=nan",
    ):
        with pytest.raises(InvalidInputError):
            parse_arm_uri(bad)


def test_calibration_round_trip_and_signs():
    cal = Calibration((1024.0, 3072.0, 2048.0), (1.0, -1.0, 1.0))
    assert cal.ticks_of((0.0, 0.0, 0.0)) == (1024, 3072, 2048)
    assert cal.ticks_of((math.pi / 2, math.pi / 2, -math.pi / 4)) == (2048, 2048, 1536)
    th = cal.theta_of([2048, 2048, 1536])
    assert th == pytest.approx((math.pi / 2, math.pi / 2, -math.pi / 4))


def test_startup_sets_position_mode_profiles_and_torque(bus, arm):
    for i in (1, 2, 3):
        s = bus.servo(i)
        assert s.get("operating_mode") == 3
        assert s.get("torque_enable") == 1
        assert s.get("profile_velocity") == P.arm_servo.profile_velocity
    # Torque on holds the present position (no jump to an old goal).
    assert [bus.servo(i).get("goal_position") for i in (1, 2, 3)] == [1500, 1600, 1700]
    st = arm.read_state()
    assert st.ok and st.torque_enabled
    assert st.theta == pytest.approx(Calibration.from_params(P.arm_servo).theta_of([1500, 1600, 1700]))


def test_servos_follow_targets_one_sync_write_and_read_per_cycle(bus, arm):
    target = (0.4, 0.9, 1.2)
    arm.send_joint_targets(target)
    assert cycles_pass(arm, 1)  # from here every cycle has a goal to write

    def counts() -> tuple[int, int, int, int]:
        n = bus.instructions
        return arm.stats()["cycles"], n[p2.SYNC_WRITE], n[p2.SYNC_READ], n[p2.WRITE]

    c0, sw0, sr0, w0 = on_bus(arm, counts)
    for _ in range(20):  # a goal each cycle, as the control loop sends them
        arm.send_joint_targets(target)
        assert cycles_pass(arm, 1)
    assert wait_for(
        lambda: max(abs(a - b) for a, b in zip(arm.read_state().theta, target, strict=True)) < 0.002
    )
    c1, sw1, sr1, w1 = on_bus(arm, counts)
    # Exactly one sync write and one sync read per cycle (lost replies are not retried within a
    # cycle), and never a per-servo write of a goal.
    assert c1 - c0 >= 20
    assert (sw1 - sw0, sr1 - sr0, w1 - w0) == (c1 - c0, c1 - c0, 0)
    assert arm.read_state().cycle_hz > 0  # measured and published (its value: make bench)


def test_targets_outside_the_joint_range_never_reach_the_bus(bus, arm):
    good = (0.3, 0.4, 0.5)
    arm.send_joint_targets(good)
    goals = list(CAL.ticks_of(good))
    assert wait_for(lambda: [bus.servo(i).get("goal_position") for i in (1, 2, 3)] == goals)
    for bad in ((math.nan, 0.1, 0.1), (0.1, math.inf, 0.1), (0.1, 0.1, 3.0), (-0.5, 0.1, 0.1)):
        with pytest.raises(InvalidInputError):
            arm.send_joint_targets(bad)
    # Three more cycles, each writing the goal the driver holds: a bad one would be on the bus now.
    c0, sw0 = on_bus(arm, lambda: (arm.stats()["cycles"], bus.instructions[p2.SYNC_WRITE]))
    assert wait_for(lambda: arm.stats()["cycles"] >= c0 + 3)
    assert bus.instructions[p2.SYNC_WRITE] >= sw0 + 3
    assert [bus.servo(i).get("goal_position") for i in (1, 2, 3)] == goals


def test_signed_present_values_convert(bus):
    """Negative present position, velocity and current come back signed (the SDK returns unsigned)."""
    import dataclasses

    from pliant.hardware.dynamixel import _s16, _s32

    assert (_s32(0xFFFFFFCE), _s16(0xFF38), _s32(50)) == (-50, -200, 50)
    a = dataclasses.replace(P.arm_servo, zero_ticks=(100.0, 1024.0, 1024.0))
    p = dataclasses.replace(P, arm_servo=a)
    plant = bus.servo(1).plant
    plant.pos[0] = plant.goal[0] = -50.0  # type: ignore[attr-defined]  pushed below the range
    plant.rate = 1e-3  # type: ignore[attr-defined]  and it stays there while we look
    arm = DynamixelArm(bus.uri(**MARGINS), p)
    try:
        th = arm.read_state().theta[0]
        assert th == pytest.approx(-150 * 2 * math.pi / 4096)
    finally:
        arm.close()


class CountingPlant(IdealPlant):
    """Servos whose present position counts the reads of it (1000, 1001, ...): each reading says
    which request it answers, so a reply one cycle behind is told from a current one exactly."""

    def __init__(self) -> None:
        super().__init__()
        self.reads = [0, 0, 0]

    def present(self, i: int) -> tuple[int, int, int]:
        self.reads[i] += 1
        return 1000 + self.reads[i] % 1000, 0, 0


def test_late_reply_is_a_timeout_not_a_fault_and_readings_are_current_again():
    """A reply later than the driver's timeout: an error, not a servo fault, and afterwards each
    reading the driver publishes is the servo's latest (exactly, by the counting plant), not one
    cycle behind. (Protocol 2.0 has no sequence numbers: a reply that arrives after the next request
    went out is read once as its answer; the SDK clears the port before each request.)"""
    plant = CountingPlant()
    with DxlBus.xl330s(plant) as b:
        arm = DynamixelArm(b.uri(**MARGINS), P)
        try:

            def current() -> bool:  # the driver shows the latest reading, not the one before it
                ticks, reads = on_bus(arm, lambda: (CAL.ticks_of(arm.read_state().theta)[0], plant.reads[0]))
                return ticks == 1000 + reads % 1000

            assert wait_for(current)
            late = b.servo(1)
            # One reply a second late: after the driver's 102 ms timeout however busy the machine
            # (the bus is blocked meanwhile, as a half-duplex bus is), shorter than the 3 s fault margin.
            late.late_s, late.late_count = 1.0, 1
            assert wait_for(lambda: late.late_count == 0)  # it went out, late
            assert wait_for(lambda: any("servo 1" in e for e in list(arm.errors))), list(arm.errors)
            assert cycles_pass(arm, 5)
            assert wait_for(current)  # current again
            assert arm.read_state().ok  # one late reply is noise, not a fault
        finally:
            arm.close()


def test_missing_servo_is_reported_as_missing_and_recovers(bus, arm):
    bus.servo(2).missing = True
    assert wait_for(lambda: [s.fault for s in arm.read_state().servos] == ["", "missing", ""])
    bus.servo(2).missing = False
    assert wait_for(lambda: arm.read_state().ok)


@pytest.mark.parametrize("kind", ["overload", "overheating", "voltage"])
def test_hardware_alarm_is_typed(bus, arm, kind):
    bus.servo(3).alarm(kind)
    assert wait_for(lambda: arm.read_state().servos[2].fault == kind)
    assert arm.read_state().servos[0].ok and arm.read_state().servos[1].ok
    assert bus.servo(3).get("torque_enable") == 0  # the servo shut down, as its Shutdown bits say
    arm.reboot(3)
    assert wait_for(lambda: arm.read_state().ok)


def test_torque_off_and_limit(bus, arm):
    arm.set_torque(False)
    assert wait_for(lambda: all(bus.servo(i).get("torque_enable") == 0 for i in (1, 2, 3)))
    assert wait_for(lambda: not arm.read_state().torque_enabled)
    arm.limit_torque(0.3)
    assert wait_for(lambda: all(bus.servo(i).get("goal_pwm") == round(0.3 * 885) for i in (1, 2, 3)))
    arm.set_torque(True)
    assert wait_for(lambda: all(bus.servo(i).get("torque_enable") == 1 for i in (1, 2, 3)))


def test_startup_errors_are_clear():
    plant = IdealPlant()
    with DxlBus.xl330s(plant, ids=(1, 2, 4)) as b:
        with pytest.raises(ServoFault, match="servo 3: missing"):
            DynamixelArm(b.uri(**MARGINS).replace("ids=1,2,4", "ids=1,2,3"), P)
    servos = [EmulatedServo(i, k, plant, model=1030) for k, i in enumerate((1, 2, 3))]
    with DxlBus(servos) as b:
        with pytest.raises(ServoFault, match="wrong model"):
            DynamixelArm(b.uri(**MARGINS), P)
    with pytest.raises(Exception, match="cannot open"):
        DynamixelArm("dynamixel:///dev/does-not-exist?ids=1,2,3", P)


def test_arm_setup_brings_factory_servos_to_1mbps_and_zero_return_delay():
    plant = IdealPlant()
    with DxlBus.xl330s(plant, baud_register=1, return_delay=250) as b:
        with pytest.raises(ServoFault, match="missing"):  # at 1 Mbps the factory servos are silent
            DynamixelArm(b.uri(**MARGINS), P)
        lines: list[str] = []
        report = arm_setup(b.path, (1, 2, 3), out=lines.append, latency_ms=MARGINS["latency_ms"])
        assert all(r["baud"] == 1_000_000 and r["return_delay"] == 0 for r in report.values())
        assert all(
            b.servo(i).get("baud_rate") == 3 and b.servo(i).get("return_delay_time") == 0 for i in (1, 2, 3)
        )
        assert any("57600" in s for s in lines)
        arm = DynamixelArm(b.uri(**MARGINS), P)
        assert arm.read_state().ok
        arm.close()


class LosesItsBaudStatus(EmulatedServo):
    """A servo whose status packet for the Baud Rate write is lost on the wire (it has switched to
    the new rate, as a real one does right after that status)."""

    lose_next = False

    def write(self, addr: int, data: bytes) -> int:
        self.lose_next = addr == 8
        return super().write(addr, data)


class LossyBus(DxlBus):
    def _send(self, replies, t_rx, instr_len):  # noqa: ANN001, ANN202
        kept = [(s, pkt) for s, pkt in replies if not getattr(s, "lose_next", False)]
        for s, _ in replies:
            s.lose_next = False
        if kept:
            super()._send(kept, t_rx, instr_len)
        else:
            self._occupy(t_rx, instr_len)


def test_arm_setup_survives_a_lost_status_of_the_baud_rate_write():
    """Retried at the old rate, the write would go unheard (the servo switched): the check at the
    new rate decides instead."""
    plant = IdealPlant()
    servos = [LosesItsBaudStatus(1, 0, plant, baud_register=1, return_delay=250)]
    servos += [EmulatedServo(i, k, plant, baud_register=1, return_delay=250) for k, i in ((1, 2), (2, 3))]
    with LossyBus(servos) as b:
        lines: list[str] = []
        report = arm_setup(b.path, (1, 2, 3), out=lines.append, latency_ms=MARGINS["latency_ms"])
        assert all(r["baud"] == 1_000_000 and r["return_delay"] == 0 for r in report.values())
        assert any("servo 1: no status after the baud rate write" in s for s in lines), lines
