"""The arm driver and the unmodified dynamixel-sdk against the Protocol 2.0 servo emulator on a pty,
and the emulator against the e-manual's example packets."""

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
from pliant.hardware.sitl.dxl_emulator import DxlBus, EmulatedServo, IdealPlant
from tests.polling import wait_for as _wait_for
from tests.unit.test_dxl_protocol import EMANUAL

P = default_params()


def wait_for(pred, timeout=2.0, dt=0.005):  # noqa: ANN001, ANN201
    return _wait_for(pred, timeout, dt)


@pytest.fixture
def bus():
    plant = IdealPlant(start_ticks=[1500, 1600, 1700])
    b = DxlBus.xl330s(plant).start()
    yield b
    b.stop()


@pytest.fixture
def arm(bus):
    # Real-bus timing margins (the emulator runs in this quiet process): a 10 ms timeout, faults after 50 ms.
    a = DynamixelArm(bus.uri(latency_ms=4, fault_ms=50), P)
    yield a
    a.close()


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
        host.write(bytes.fromhex(EMANUAL["sync_write_150_170"]))
        assert wait_for(lambda: servos[1].get("goal_position") == 170)
        assert servos[0].get("goal_position") == 150
        assert host.read(1) == b""  # sync write: no status packet


def test_emulator_errors_follow_the_emanual(bus):
    import dynamixel_sdk as sdk

    port = sdk.PortHandler(bus.path)
    port.openPort()
    port.setBaudRate(1_000_000)
    ph = sdk.PacketHandler(2.0)
    try:
        assert ph.write1ByteTxRx(port, 1, 64, 1) == (0, 0)  # torque on
        res, err = ph.write1ByteTxRx(port, 1, 11, 1)  # EEPROM with torque on
        assert res == 0 and err == 7  # access error
        res, err = ph.write4ByteTxRx(port, 1, 132, 5)  # read-only
        assert err == 7
        res, err = ph.write4ByteTxRx(port, 1, 116, 5000)  # beyond the position limit
        assert err == 6  # data limit error
        res, err = ph.write2ByteTxRx(port, 1, 116, 5)  # half an item
        assert err == 5  # data length error
        model, res, err = ph.ping(port, 2)
        assert (model, res, err) == (1200, 0, 0)
        bus.servo(2).alarm("overload")
        model, res, err = ph.ping(port, 2)
        assert err & 0x80  # hardware alert flag on every status
        hw, res, _ = ph.read1ByteTxRx(port, 2, 70)
        assert decode_hardware_error(hw) == "overload"
    finally:
        port.closePort()


def test_wire_timing_models_one_megabit_and_return_delay():
    import dynamixel_sdk as sdk

    plant = IdealPlant()
    for rdt, lo_ms in ((0, 0.6), (250, 0.6 + 1.5)):
        with DxlBus.xl330s(plant, return_delay=rdt, wire_timing=True) as b:
            port = sdk.PortHandler(b.path)
            port.openPort()
            port.setBaudRate(1_000_000)
            read = sdk.GroupSyncRead(port, sdk.PacketHandler(2.0), 132, 4)
            for i in (1, 2, 3):
                read.addParam(i)
            times = []
            for _ in range(30):
                t0 = time.perf_counter()
                assert read.txRxPacket() == 0
                times.append(time.perf_counter() - t0)
            port.closePort()
            med = sorted(times)[len(times) // 2] * 1e3
            # 17 B request + 3 x 15 B status at 10 us/B = 0.62 ms, plus 3 x 0.5 ms at the default delay.
            assert lo_ms <= med < lo_ms + 3.0, (rdt, med)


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
    n0 = bus.packets
    c0 = arm.stats()["cycles"]
    for _ in range(150):
        arm.send_joint_targets(target)
        time.sleep(0.004)
    assert wait_for(
        lambda: max(abs(a - b) for a, b in zip(arm.read_state().theta, target, strict=True)) < 0.002
    )
    cycles = arm.stats()["cycles"] - c0
    packets = bus.packets - n0
    # Two packets per cycle (sync write + sync read) plus the 2 Hz temperature reads.
    assert 2 * cycles <= packets <= 2 * cycles + cycles / 10 + 10
    assert arm.read_state().cycle_hz > 100


def test_targets_outside_the_joint_range_never_reach_the_bus(bus, arm):
    before = [bus.servo(i).get("goal_position") for i in (1, 2, 3)]
    for bad in ((math.nan, 0.1, 0.1), (0.1, math.inf, 0.1), (0.1, 0.1, 3.0), (-0.5, 0.1, 0.1)):
        with pytest.raises(InvalidInputError):
            arm.send_joint_targets(bad)
    time.sleep(0.05)
    assert [bus.servo(i).get("goal_position") for i in (1, 2, 3)] == before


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
    arm = DynamixelArm(bus.uri(), p)
    try:
        th = arm.read_state().theta[0]
        assert th == pytest.approx(-150 * 2 * math.pi / 4096)
    finally:
        arm.close()


def test_late_reply_is_a_timeout_then_flushed_not_read_as_the_next_answer(bus, arm):
    target = (0.3, 0.3, 0.3)
    for _ in range(60):
        arm.send_joint_targets(target)
        time.sleep(0.004)
    bus.servo(1).late_s, bus.servo(1).late_count = 0.02, 1  # one reply 20 ms late
    target2 = (0.8, 0.8, 0.8)
    for _ in range(200):
        arm.send_joint_targets(target2)
        time.sleep(0.004)
    st = arm.read_state()
    assert any("servo 1" in e for e in arm.errors)
    assert st.ok
    # Readings are current, not one cycle behind: they match the plant's present position.
    plant = bus.servo(1).plant
    assert st.theta[0] == pytest.approx(
        Calibration.from_params(P.arm_servo).theta_of([round(plant.pos[0])] * 3)[0], abs=0.01
    )  # type: ignore[attr-defined]


def test_missing_servo_is_reported_as_missing_and_recovers(bus, arm):
    bus.servo(2).missing = True
    assert wait_for(lambda: [s.fault for s in arm.read_state().servos] == ["", "missing", ""], 3.0)
    bus.servo(2).missing = False
    assert wait_for(lambda: arm.read_state().ok, 3.0)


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
            DynamixelArm(b.uri().replace("ids=1,2,4", "ids=1,2,3"), P)
    servos = [EmulatedServo(i, k, plant, model=1030) for k, i in enumerate((1, 2, 3))]
    with DxlBus(servos) as b:
        with pytest.raises(ServoFault, match="wrong model"):
            DynamixelArm(b.uri(), P)
    with pytest.raises(Exception, match="cannot open"):
        DynamixelArm("dynamixel:///dev/does-not-exist?ids=1,2,3", P)


def test_arm_setup_brings_factory_servos_to_1mbps_and_zero_return_delay():
    plant = IdealPlant()
    with DxlBus.xl330s(plant, baud_register=1, return_delay=250) as b:
        with pytest.raises(ServoFault, match="missing"):  # at 1 Mbps the factory servos are silent
            DynamixelArm(b.uri(), P)
        lines: list[str] = []
        report = arm_setup(b.path, (1, 2, 3), out=lines.append)
        assert all(r["baud"] == 1_000_000 and r["return_delay"] == 0 for r in report.values())
        assert all(
            b.servo(i).get("baud_rate") == 3 and b.servo(i).get("return_delay_time") == 0 for i in (1, 2, 3)
        )
        assert any("57600" in s for s in lines)
        arm = DynamixelArm(b.uri(), P)
        assert arm.read_state().ok
        arm.close()
