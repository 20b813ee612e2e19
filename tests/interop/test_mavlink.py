"""The MAVLink driver against the SITL autopilot, and real third-party peers against the SITL:
MAVSDK (a ground station library with its own C++ MAVLink stack) and pymavlink's mavlogdump."""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pliant.control import _fast
from pliant.control.params import default_params
from pliant.hardware.backend import BackendError, DeviceTimeout, LinkLost, LinkStatus, PoseSetpoint
from pliant.hardware.mavlink import MavlinkFlight, mav
from pliant.hardware.sitl.rig import SitlConfig, SitlRig
from pliant.web.embedded import free_port
from tests.polling import wait_for as _wait_for

P = default_params()


def wait_for(pred, timeout=5.0, dt=0.01):  # noqa: ANN001, ANN201
    return _wait_for(pred, timeout, dt)


@pytest.fixture
def rig(sitl_rig):
    return sitl_rig


@pytest.fixture
def fc(rig, tmp_path):
    d = MavlinkFlight(rig.fc_uri, P, tlog=tmp_path / "link.tlog")
    assert wait_for(lambda: d.link == LinkStatus.OK), "no link to the SITL autopilot"
    yield d
    d.close()


def test_state_matches_the_simulator(rig, fc):
    assert wait_for(lambda: rig.autopilot.streams[mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION].interval_s == 0.004)
    time.sleep(0.3)
    s = fc.read_state()
    tr = rig.sim.truth()
    assert math.dist(s.p_WB, tr.p_WB) < 0.01  # mocap-like estimate: mm noise, 5 ms latency
    assert abs(sum(a * b for a, b in zip(s.q_WB, tr.q_WB, strict=True))) > 0.9999
    assert s.landed and not s.armed
    assert s.battery_V == pytest.approx(rig.sim.battery_voltage(), abs=0.01)
    assert s.battery_remaining == pytest.approx(rig.sim.battery_remaining(), abs=0.01)
    # SET_MESSAGE_INTERVAL took: about 250 + 250 state messages per second arrive.
    n0, t0 = fc.counters["rx"], time.monotonic()
    time.sleep(1.0)
    rate = (fc.counters["rx"] - n0) / (time.monotonic() - t0)
    assert 400 < rate < 600, rate


def test_arm_is_acknowledged_and_a_refusal_is_named(rig, fc):
    rig.autopilot.prearm_ok = False
    with pytest.raises(BackendError, match="DENIED"):
        fc.arm()
    assert not rig.sim.armed
    rig.autopilot.prearm_ok = True
    fc.arm()
    assert rig.sim.armed
    assert wait_for(lambda: fc.read_state().armed)
    with pytest.raises(BackendError, match="UNSUPPORTED"):
        fc.command(mav.MAV_CMD_DO_FLIGHTTERMINATION, 1)
    fc.disarm()  # non-blocking, retried by the owner thread
    assert wait_for(lambda: not rig.sim.armed)


def test_kill_force_disarms_in_the_air(rig, fc):
    fc.arm()
    fc.command_mode = "setpoint"
    for _ in range(150):
        fc.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, 0.0))
        time.sleep(0.02)
    assert not rig.sim.landed
    fc.disarm()  # a plain disarm in the air is refused
    time.sleep(0.3)
    assert rig.sim.armed
    t0 = time.monotonic()
    fc.kill()
    assert wait_for(lambda: not rig.sim.armed, 1.0)
    assert time.monotonic() - t0 < 0.2


def test_link_loss_is_detected_and_streams_come_back(rig, fc):
    acks0 = rig.autopilot.counters["rx"]
    rig.autopilot.silent = True
    t0 = time.monotonic()
    assert wait_for(lambda: fc.link == LinkStatus.LOST, 4.0)
    lost_after = time.monotonic() - t0
    assert 1.0 < lost_after < fc.heartbeat_timeout_s + 1.2
    assert fc.read_state().link == LinkStatus.LOST
    with pytest.raises(LinkLost):
        fc.arm()
    rig.autopilot.silent = False
    assert wait_for(lambda: fc.link == LinkStatus.OK, 4.0)
    assert any("link lost" in e for e in fc.events) and any("link up" in e for e in fc.events)
    # The driver asked for its streams again after the link came back.
    assert wait_for(lambda: rig.autopilot.counters["rx"] > acks0 + 5)


def test_no_flight_controller_means_link_lost():
    d = MavlinkFlight(f"udpout://127.0.0.1:{free_port()}", P, heartbeat_timeout_s=0.5)
    try:
        time.sleep(0.7)
        assert d.read_state().link == LinkStatus.LOST
        with pytest.raises(LinkLost):
            d.arm()
        d.kill()  # must not raise
    finally:
        d.close()


def test_signing(tmp_path):
    key = os.urandom(32)
    r = SitlRig(P, SitlConfig(mavlink_bind=("127.0.0.1", 0), signing_key=key)).start()
    try:
        good = MavlinkFlight(r.fc_uri, P, signing_key=key)
        assert wait_for(lambda: good.link == LinkStatus.OK)
        good.arm()
        assert r.sim.armed
        good.disarm()
        assert wait_for(lambda: not r.sim.armed)
        good.close()
        bad0 = r.autopilot.counters["bad"]
        # Unsigned: the autopilot drops every packet, so the arm command is never acknowledged.
        unsigned = MavlinkFlight(r.fc_uri, P, retries=1)
        assert wait_for(lambda: unsigned.link == LinkStatus.OK)  # it can still listen
        with pytest.raises(DeviceTimeout, match="no COMMAND_ACK"):
            unsigned.arm()
        assert r.autopilot.counters["bad"] > bad0 and not r.sim.armed
        unsigned.close()
        # A wrong key: the driver rejects the autopilot's packets too; the link never comes up.
        wrong = MavlinkFlight(r.fc_uri, P, signing_key=os.urandom(32))
        time.sleep(2.0)
        assert wrong.link == LinkStatus.LOST and wrong.counters["bad"] > 0
        wrong.close()
    finally:
        r.stop()


def test_setpoint_mode_flies_to_the_pitch_and_yaw_asked(rig):
    d = MavlinkFlight(rig.fc_uri, P, mode="setpoint")
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK)
        d.arm()
        pitch, yaw = math.radians(10.0), math.radians(30.0)
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:
            d.send_setpoint(PoseSetpoint((0.3, -0.2, -1.0), pitch, yaw))
            time.sleep(0.02)
        tr = rig.sim.truth()
        roll_t, pitch_t, yaw_t = _fast.euler_of(_fast.quat_to_mat(tr.q_WB))
        assert math.dist(tr.p_WB, (0.3, -0.2, -1.0)) < 0.03
        assert math.degrees(pitch_t) == pytest.approx(10.0, abs=1.0)
        assert math.degrees(yaw_t) == pytest.approx(30.0, abs=1.0)
        assert abs(math.degrees(roll_t)) < 1.0
        # The driver keeps streaming the last setpoint at its steady rate while the caller is quiet.
        n0 = rig.autopilot.counters["setpoints"]
        time.sleep(0.5)
        assert rig.autopilot.counters["setpoints"] - n0 >= 20
        assert rig.autopilot.mode == "setpoint"
        # The companion goes away: the autopilot holds where it is (its own failsafe), it does not fall.
        d.close()
        p_stop = rig.sim.truth().p_WB
        time.sleep(1.5)
        assert rig.autopilot.mode == "hold"
        assert math.dist(rig.sim.truth().p_WB, p_stop) < 0.05
    finally:
        d.close()


def test_mavlogdump_reads_the_tlog(rig, fc, tmp_path):
    fc.arm()
    time.sleep(1.2)
    fc.close()
    tlog = tmp_path / "link.tlog"
    dump = Path(sys.executable).parent / "mavlogdump.py"
    out = subprocess.run(
        [sys.executable, str(dump), "--types", "HEARTBEAT,COMMAND_LONG,COMMAND_ACK,ATTITUDE_QUATERNION", str(tlog)],
        capture_output=True, text=True, timeout=60, check=True, env={**os.environ, "MAVLINK20": "1"},
    ).stdout  # fmt: skip
    lines = out.splitlines()
    assert any("HEARTBEAT" in s and "type : 18" in s for s in lines)  # ours (onboard controller)
    assert any("HEARTBEAT" in s and "type : 21" in s for s in lines)  # the autopilot's
    assert any("COMMAND_LONG" in s and "command : 400" in s for s in lines)
    assert any("COMMAND_ACK" in s and "command : 400" in s and "result : 0" in s for s in lines)
    assert sum("ATTITUDE_QUATERNION" in s for s in lines) > 100


def test_mavsdk_ground_station_discovers_reads_and_arms():
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync

    port = free_port()
    r = SitlRig(P, SitlConfig(mavlink_bind=("127.0.0.1", 0), mavlink_outs=(("127.0.0.1", port),))).start()

    async def go() -> None:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10)
        tel = TelemetryAsync(system)
        async for q in tel.subscribe_attitude_quaternion():
            tq = r.sim.truth().q_WB
            assert abs(q.w * tq[0] + q.x * tq[1] + q.y * tq[2] + q.z * tq[3]) > 0.9999
            break
        async for pv in tel.subscribe_position_velocity_ned():
            tp = r.sim.truth().p_WB
            assert math.dist((pv.position.north_m, pv.position.east_m, pv.position.down_m), tp) < 0.01
            break
        async for b in tel.subscribe_battery():
            assert b.voltage_v == pytest.approx(r.sim.battery_voltage(), abs=0.01)
            assert b.remaining_percent == pytest.approx(100 * r.sim.battery_remaining(), abs=1)
            break
        async for h in tel.subscribe_health():
            assert h.is_armable and h.is_local_position_ok
            break
        await ActionAsync(system).arm()
        assert r.sim.armed

    try:
        asyncio.run(asyncio.wait_for(go(), 30))
    finally:
        r.stop()


def test_mavproxy_forwards_between_the_sitl_and_the_driver(rig, tmp_path):
    """MAVProxy (daemon mode) between the autopilot and pliant, as on a shared telemetry setup."""
    exe = Path(sys.executable).parent / "mavproxy.py"
    if not exe.exists():
        pytest.skip("mavproxy.py not installed (make installs it with --no-deps)")
    port = free_port()
    mp = subprocess.Popen(
        [sys.executable, str(exe), f"--master=udpout:127.0.0.1:{rig.autopilot.port}", f"--out=udpin:127.0.0.1:{port}",
         "--daemon", f"--state-basedir={tmp_path}", f"--logfile={tmp_path / 'mavproxy.tlog'}",
         "--default-modules=link,log,cmdlong,mode,arm,param"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert wait_for(lambda: rig.autopilot.counters["rx"] > 0, 20), "MAVProxy never reached the autopilot"
        d = MavlinkFlight(f"udpout://127.0.0.1:{port}", P)
        try:
            assert wait_for(lambda: d.link == LinkStatus.OK, 10), list(d.events)
            # The driver found the autopilot (1, 1), not MAVProxy's own heartbeat (255, 230).
            assert d.target == (1, 1)
            assert math.dist(d.read_state().p_WB, rig.sim.truth().p_WB) < 0.01
            d.arm()
            assert rig.sim.armed
            time.sleep(1.5)  # the next heartbeat tells MAVProxy
        finally:
            d.close()
    finally:
        mp.terminate()
        out = mp.communicate(timeout=15)[0]
    assert "ARMED" in out  # MAVProxy saw it too


def test_serial_link_on_a_pty():
    """The serial:// path (the Pixhawk's USB port) against a minimal pymavlink vehicle on a pty."""
    import threading
    import tty

    from pymavlink.dialects.v20 import ardupilotmega as m2

    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)

    class Out:
        def write(self, b: bytes) -> None:
            os.write(master, b)

    v = m2.MAVLink(Out(), srcSystem=1, srcComponent=1)
    stop = threading.Event()
    seen: list[str] = []

    def vehicle() -> None:
        k = 0
        os.set_blocking(master, False)
        while not stop.is_set():
            if k % 50 == 0:
                v.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 0, 0, m2.MAV_STATE_STANDBY)
            v.attitude_quaternion_send(k, 0.9659258, 0.0, 0.2588190, 0.0, 0.1, -0.2, 0.3, [0, 0, 0, 0])
            v.local_position_ned_send(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
            try:
                for msg in v.parse_buffer(os.read(master, 4096)) or []:
                    seen.append(msg.get_type())
            except BlockingIOError:
                pass
            k += 1
            time.sleep(0.02)

    t = threading.Thread(target=vehicle, daemon=True)
    t.start()
    d = MavlinkFlight(f"serial://{os.ttyname(slave)}:921600", P)
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK, 5), list(d.events)
        s = d.read_state()
        assert s.p_WB == pytest.approx((1.0, 2.0, -3.0)) and s.v_WB == pytest.approx((0.1, 0.2, 0.3))
        _, pitch, _ = _fast.euler_of(_fast.quat_to_mat(s.q_WB))
        assert math.degrees(pitch) == pytest.approx(30.0, abs=0.01)
        assert s.w_B == pytest.approx((0.1, -0.2, 0.3))
        assert wait_for(lambda: "HEARTBEAT" in seen and "COMMAND_LONG" in seen)  # ours, and interval requests
        stop.set()
        assert wait_for(lambda: d.link == LinkStatus.LOST, 4)
    finally:
        stop.set()
        d.close()
        os.close(master)
        os.close(slave)


def test_setpoint_mode_switches_the_autopilot_into_its_offboard_mode():
    """An autopilot that follows setpoints only in its offboard mode (custom mode 6, granted only
    while a stream runs, as PX4): without the mode switch it stays on the ground; with
    ``setpoint_custom_mode`` the driver asks for it once the stream runs, and it flies."""
    cfg = SitlConfig(mavlink_bind=("127.0.0.1", 0), autopilot={"setpoint_mode": 6})
    r = SitlRig(P, cfg).start()
    try:
        for custom, flies in ((None, False), (6, True)):
            d = MavlinkFlight(r.fc_uri, P, mode="setpoint", setpoint_custom_mode=custom)
            try:
                assert wait_for(lambda: d.link == LinkStatus.OK)  # noqa: B023
                d.arm()
                t_end = time.monotonic() + 3.0
                while time.monotonic() < t_end:
                    d.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, 0.0))
                    time.sleep(0.02)
                assert (r.sim.truth().p_WB[2] < -0.5) == flies, (custom, r.autopilot.events)
                assert (r.autopilot.custom_mode == 6) == flies
                if flies:
                    assert any("custom mode 6 set" in e for e in d.events)
                d.kill()
                assert wait_for(lambda: not r.sim.armed, 1.0)
            finally:
                d.close()
            with r.lock:
                r.sim.reset()
    finally:
        r.stop()


def test_udpin_listens_for_an_autopilot_that_sends_first():
    """``udpin://``: pliant listens; the autopilot (or a telemetry radio bridge) sends to it."""
    port = free_port()
    r = SitlRig(P, SitlConfig(mavlink_bind=("127.0.0.1", 0), mavlink_outs=(("127.0.0.1", port),))).start()
    d = MavlinkFlight(f"udpin://127.0.0.1:{port}", P)
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK)
        d.arm()  # replies go back to the address the autopilot sends from
        assert r.sim.armed
    finally:
        d.close()
        r.stop()


def test_serial_link_reopens_when_the_device_comes_back(tmp_path):
    """Unplugged and plugged back (a udev symlink such as /dev/serial/by-id/... pointing at a new
    device): the driver goes LOST, retries once a second without spinning, and reconnects."""
    import threading
    import tty

    from pymavlink.dialects.v20 import ardupilotmega as m2

    link = tmp_path / "fc"

    def plug() -> tuple[int, int, threading.Event]:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        if link.is_symlink():
            link.unlink()
        link.symlink_to(os.ttyname(slave))

        class Out:
            def write(self, b: bytes) -> None:
                os.write(master, b)

        v = m2.MAVLink(Out(), srcSystem=1, srcComponent=1)
        stop = threading.Event()

        def run() -> None:
            os.set_blocking(master, False)
            while not stop.is_set():
                v.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 0, 0, m2.MAV_STATE_STANDBY)
                v.attitude_quaternion_send(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0, 0, 0, 0])
                try:
                    os.read(master, 4096)
                except BlockingIOError:
                    pass
                time.sleep(0.05)

        threading.Thread(target=run, daemon=True).start()
        return master, slave, stop

    master, slave, stop = plug()
    d = MavlinkFlight(f"serial://{link}:921600", P)
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK)
        stop.set()
        time.sleep(0.1)
        os.close(master)
        os.close(slave)
        link.unlink()
        assert wait_for(lambda: d.link == LinkStatus.LOST, 4)
        c0 = time.process_time()
        time.sleep(2.0)
        assert time.process_time() - c0 < 0.5  # waiting, not spinning
        master, slave, stop = plug()
        assert wait_for(lambda: d.link == LinkStatus.OK, 5), list(d.events)
        assert d.counters["reconnects"] >= 1
    finally:
        stop.set()
        d.close()
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


def test_odometry_stream_matches_the_simulator(rig):
    d = MavlinkFlight(rig.fc_uri, P, odometry=True)
    try:
        assert wait_for(lambda: rig.autopilot.streams.get(mav.MAVLINK_MSG_ID_ODOMETRY) is not None)
        assert wait_for(lambda: rig.autopilot.streams[mav.MAVLINK_MSG_ID_ODOMETRY].interval_s == 0.004)
        d.arm()
        d.command_mode = "setpoint"
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:  # climb and turn, then head north: yawed 90 deg, moving
            d.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, math.radians(90.0)))
            time.sleep(0.02)
        for _ in range(30):
            d.send_setpoint(PoseSetpoint((1.5, 0.0, -1.0), 0.0, math.radians(90.0)))
            time.sleep(0.02)
        s, tr = d.read_state(), rig.sim.truth()
        assert math.hypot(*tr.v_WB) > 0.2, tr.v_WB  # a velocity worth rotating
        assert math.dist(s.p_WB, tr.p_WB) < 0.02
        assert math.dist(s.v_WB, tr.v_WB) < 0.05  # NED, rotated back from the body frame
        assert abs(sum(a * b for a, b in zip(s.q_WB, tr.q_WB, strict=True))) > 0.9999
        assert len(d.state_rx) > 100
    finally:
        d.close()
