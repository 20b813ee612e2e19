"""The MAVLink driver against the SITL autopilot, and real third-party peers against the SITL:
MAVSDK (a ground station library with its own C++ MAVLink stack) and pymavlink's mavlogdump.

No test here measures time: each waits (with a deadline far above what a quiet machine needs) for
an event that proves the peer has acted (a counter, an ACK, a later message, simulated time), then
asserts what happened. Rates and latencies are in ``make bench`` (bench/drivers.py)."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from pliant.control import _fast
from pliant.control.frames import quat_to_rot
from pliant.control.params import default_params
from pliant.hardware.backend import BackendError, DeviceTimeout, LinkLost, LinkStatus, PoseSetpoint
from pliant.hardware.mavlink import MavlinkFlight, mav
from pliant.hardware.sitl.rig import SitlConfig, SitlRig
from pliant.web.embedded import free_port
from tests.polling import wait_for as _wait_for
from tests.polling import wait_value

P = default_params()
ATT, LPN = mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def wait_for(pred, timeout=20.0, dt=0.01):  # noqa: ANN001, ANN201
    return _wait_for(pred, timeout, dt)


def events(d: MavlinkFlight) -> list[str]:
    """The driver's events: a deque its thread appends to, copied in one C call (atomic under the
    GIL); a generator over the deque itself can meet an append and raise."""
    return list(d.events)


def sim_seconds_pass(sim, seconds: float) -> bool:  # noqa: ANN001
    """Wait until the simulator (advanced to the wall clock by the autopilot) has run ``seconds``."""
    t0 = sim.t
    return wait_for(lambda: sim.t >= t0 + seconds, 30.0 + 10.0 * seconds)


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
    # SET_MESSAGE_INTERVAL took: the autopilot streams both state messages at the 250 Hz asked for
    # (the rate they arrive at is measured by make bench).
    assert wait_for(lambda: all(rig.autopilot.streams[i].interval_s == 0.004 for i in (ATT, LPN)))
    # Every message the state is made of has arrived (the driver's defaults would pass the checks).
    kinds = ("HEARTBEAT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "BATTERY_STATUS", "EXTENDED_SYS_STATE")
    assert wait_for(lambda: all(fc.received[k] for k in kinds)), fc.received
    s = fc.read_state()
    tr = rig.sim.truth()  # at rest on the ground: the estimate does not move
    assert math.dist(s.p_WB, tr.p_WB) < 0.01  # mocap-like estimate: mm noise
    assert abs(sum(a * b for a, b in zip(s.q_WB, tr.q_WB, strict=True))) > 0.9999
    assert s.landed and not s.armed
    assert s.battery_V == pytest.approx(rig.sim.battery_voltage(), abs=0.01)
    assert s.battery_remaining == pytest.approx(rig.sim.battery_remaining(), abs=0.01)
    # The streams keep coming (not one message per request).
    n_att, n_lpn = fc.received["ATTITUDE_QUATERNION"], fc.received["LOCAL_POSITION_NED"]
    assert wait_for(
        lambda: (
            fc.received["ATTITUDE_QUATERNION"] > n_att + 100
            and fc.received["LOCAL_POSITION_NED"] > n_lpn + 100
        )
    )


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
    fc.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, 0.0))  # streamed by the driver from now on
    assert wait_for(lambda: rig.sim.truth().p_WB[2] < -0.5)
    assert not rig.sim.landed
    fc.disarm()  # a plain disarm in the air is refused: the refusal (its COMMAND_ACK) says it was heard
    assert wait_for(lambda: any("disarm" in e and "DENIED" in e for e in events(fc))), events(fc)
    assert rig.sim.armed
    fc.kill()  # force-disarm, sent without waiting for an answer (its latency is in make bench)
    assert wait_for(lambda: not rig.sim.armed)
    assert rig.autopilot.events[-1] == "disarmed"


def test_link_loss_is_detected_and_streams_come_back(rig, fc):
    """When the timeout fires is tested with a fake clock (tests/unit/test_mavlink_conv.py); here,
    that a silent autopilot is noticed and that the driver asks for its streams again."""
    # All five stream requests acknowledged (none left to retry while the autopilot is silent).
    assert wait_for(
        lambda: fc.received["COMMAND_ACK"] >= 5 and rig.autopilot.streams[ATT].interval_s == 0.004
    )
    rig.autopilot.silent = True
    assert wait_for(lambda: fc.link == LinkStatus.LOST)
    assert fc.read_state().link == LinkStatus.LOST
    with pytest.raises(LinkLost):
        fc.arm()
    # The autopilot forgets the driver's request (as after a reboot); only a new request restores it.
    rig.autopilot.streams[ATT] = dataclasses.replace(rig.autopilot.streams[ATT], interval_s=0.02)
    rig.autopilot.silent = False
    assert wait_for(lambda: fc.link == LinkStatus.OK)
    assert any("link lost" in e for e in events(fc)) and any("link up" in e for e in events(fc))
    assert wait_for(lambda: rig.autopilot.streams[ATT].interval_s == 0.004)


def test_no_flight_controller_means_link_lost():
    d = MavlinkFlight(f"udpout://127.0.0.1:{free_port()}", P, heartbeat_timeout_s=0.5)
    try:
        # Two heartbeats sent, 1 s apart: the owner thread has supervised the link past its 0.5 s
        # timeout (it supervises before each heartbeat), with nothing heard.
        assert wait_for(lambda: d.counters["tx"] >= 2)
        assert sum(d.received.values()) == 0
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
        good = MavlinkFlight(r.fc_uri, P, signing_key=key)  # stays connected: the witness below
        assert wait_for(lambda: good.link == LinkStatus.OK)
        good.arm()
        assert r.sim.armed
        good.disarm()
        assert wait_for(lambda: not r.sim.armed)
        # Unsigned: the autopilot drops every packet, so the arm command is never acknowledged.
        bad0 = r.autopilot.counters["bad"]
        unsigned = MavlinkFlight(r.fc_uri, P, retries=1)
        try:
            assert wait_for(lambda: unsigned.link == LinkStatus.OK)  # it can still listen
            with pytest.raises(DeviceTimeout, match="no COMMAND_ACK"):
                unsigned.arm()
            # Every packet it sent so far (the arm commands among them) reached the autopilot and was
            # dropped there; only then is "not armed" news.
            sent = unsigned.counters["tx"]
            assert wait_for(lambda: r.autopilot.counters["bad"] - bad0 >= sent)
            assert not r.sim.armed
        finally:
            unsigned.close()
        # A wrong key: the driver rejects the autopilot's packets too; the link never comes up.
        wrong = MavlinkFlight(r.fc_uri, P, signing_key=os.urandom(32))
        try:
            assert wait_for(lambda: wrong.counters["bad"] > 0)  # the autopilot sends to it
            # Two more autopilot heartbeats, seen by the witness: they went to every peer, this one too.
            hb = good.received["HEARTBEAT"]
            assert wait_for(lambda: good.received["HEARTBEAT"] >= hb + 2)
            assert wrong.link == LinkStatus.LOST and wrong.target is None
            assert sum(wrong.received.values()) == 0
        finally:
            wrong.close()
            good.close()
    finally:
        r.stop()


def test_setpoint_mode_flies_to_the_pitch_and_yaw_asked(rig):
    d = MavlinkFlight(rig.fc_uri, P, mode="setpoint")
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK)
        d.arm()
        # One call: the driver streams the last setpoint by itself while the caller is quiet.
        d.send_setpoint(PoseSetpoint((0.3, -0.2, -1.0), math.radians(10.0), math.radians(30.0)))

        def there() -> bool:
            tr = rig.sim.truth()
            roll, pitch, yaw = (math.degrees(a) for a in _fast.euler_of(_fast.quat_to_mat(tr.q_WB)))
            return math.dist(tr.p_WB, (0.3, -0.2, -1.0)) < 0.03 and (
                abs(pitch - 10.0) < 1.0 and abs(yaw - 30.0) < 1.0 and abs(roll) < 1.0
            )

        assert wait_for(there)
        assert sim_seconds_pass(rig.sim, 1.0)
        assert there()  # and it stays there: settled, not passing through
        # The stream stayed fresh without the caller (stale, the autopilot would hold instead).
        assert rig.autopilot.mode == "setpoint"
        n0 = rig.autopilot.counters["setpoints"]
        assert wait_for(lambda: rig.autopilot.counters["setpoints"] >= n0 + 20)
        # The companion goes away: the autopilot holds where it is (its own failsafe), it does not fall.
        d.close()
        assert wait_for(lambda: rig.autopilot.mode == "hold")
        p_hold = rig.sim.truth().p_WB
        assert sim_seconds_pass(rig.sim, 1.0)
        assert rig.autopilot.mode == "hold"
        assert math.dist(rig.sim.truth().p_WB, p_hold) < 0.05
    finally:
        d.close()


def test_mavlogdump_reads_the_tlog(rig, fc, tmp_path):
    fc.arm()  # returns once the COMMAND_ACK is in (and in the tlog)
    assert wait_for(lambda: fc.received["ATTITUDE_QUATERNION"] > 100)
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
    lines: list[str] = []

    def read() -> None:
        for line in mp.stdout:  # type: ignore[union-attr]
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: rig.autopilot.counters["rx"] > 0, 60), "MAVProxy never reached the autopilot"
        d = MavlinkFlight(f"udpout://127.0.0.1:{port}", P)
        try:
            assert wait_for(lambda: d.link == LinkStatus.OK), events(d)
            assert wait_for(lambda: d.received["LOCAL_POSITION_NED"] > 0)
            # The driver found the autopilot (1, 1), not MAVProxy's own heartbeat (255, 230).
            assert d.target == (1, 1)
            assert math.dist(d.read_state().p_WB, rig.sim.truth().p_WB) < 0.01
            d.arm()
            assert rig.sim.armed
            # The next heartbeat tells MAVProxy.
            assert wait_for(lambda: any("ARMED" in s for s in lines)), lines
        finally:
            d.close()
    finally:
        mp.terminate()
        mp.wait(15)
        reader.join(15)
        mp.stdout.close()  # type: ignore[union-attr]


def test_serial_link_on_a_pty():
    """The serial:// path (the Pixhawk's USB port) against a minimal pymavlink vehicle on a pty."""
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
            stop.wait(0.02)  # the vehicle's own 50 Hz

    t = threading.Thread(target=vehicle, daemon=True)
    t.start()
    d = MavlinkFlight(f"serial://{os.ttyname(slave)}:921600", P)
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK), events(d)
        assert wait_for(lambda: d.received["ATTITUDE_QUATERNION"] and d.received["LOCAL_POSITION_NED"])
        s = d.read_state()
        assert s.p_WB == pytest.approx((1.0, 2.0, -3.0)) and s.v_WB == pytest.approx((0.1, 0.2, 0.3))
        _, pitch, _ = _fast.euler_of(_fast.quat_to_mat(s.q_WB))
        assert math.degrees(pitch) == pytest.approx(30.0, abs=0.01)
        assert s.w_B == pytest.approx((0.1, -0.2, 0.3))
        assert wait_for(lambda: "HEARTBEAT" in seen and "COMMAND_LONG" in seen)  # ours, and interval requests
        stop.set()
        assert wait_for(lambda: d.link == LinkStatus.LOST)
    finally:
        stop.set()
        t.join(10)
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
                n0 = r.autopilot.counters["setpoints"]
                d.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, 0.0))  # streamed by the driver
                if flies:
                    assert wait_for(lambda: r.autopilot.custom_mode == 6), events(d)
                    assert wait_for(lambda: r.sim.truth().p_WB[2] < -0.5), r.autopilot.events
                    assert any("custom mode 6 set" in e for e in events(d))
                else:
                    # The autopilot hears the stream (it counts it) but does not follow it outside its
                    # offboard mode, and nobody asked for that mode.
                    assert wait_for(lambda: r.autopilot.counters["setpoints"] >= n0 + 50)  # noqa: B023
                    assert r.autopilot.mode == "idle" and r.autopilot.custom_mode == 0
                    assert r.sim.landed and not any("mode" in e for e in r.autopilot.events)
                d.kill()
                assert wait_for(lambda: not r.sim.armed)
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
    device): the driver goes LOST and reconnects (that it waits a second between tries instead of
    spinning is tested with a stand-in stop event in tests/unit/test_mavlink_conv.py)."""
    import tty

    from pymavlink.dialects.v20 import ardupilotmega as m2

    link = tmp_path / "fc"

    def plug() -> tuple[int, int, threading.Event, threading.Thread]:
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
                stop.wait(0.05)  # the vehicle's own 20 Hz

        t = threading.Thread(target=run, daemon=True)
        t.start()
        return master, slave, stop, t

    master, slave, stop, t = plug()
    d = MavlinkFlight(f"serial://{link}:921600", P)
    try:
        assert wait_for(lambda: d.link == LinkStatus.OK)
        stop.set()
        t.join(10)  # the vehicle is gone before its pty is
        os.close(master)
        os.close(slave)
        link.unlink()
        assert wait_for(lambda: d.link == LinkStatus.LOST)
        assert wait_for(lambda: any("cannot open" in e for e in events(d))), events(d)  # it tried
        master, slave, stop, t = plug()
        assert wait_for(lambda: d.link == LinkStatus.OK), events(d)
        assert d.counters["reconnects"] >= 1
    finally:
        stop.set()
        t.join(10)
        d.close()
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


def test_odometry_state_is_what_the_autopilot_sent_rotated_to_ned(rig):
    """Each published state is one ODOMETRY message (matched by its microsecond stamp, so no timing
    enters), with the body-frame velocity rotated to NED; flown yawed 90 deg and moving so that the
    rotation matters."""
    sent: dict[int, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = {}
    send = rig.autopilot.mav.odometry_send

    def record(time_usec, frame_id, child_frame_id, x, y, z, q, vx, vy, vz, *rest):  # noqa: ANN001, ANN202
        assert child_frame_id == mav.MAV_FRAME_BODY_FRD
        sent[time_usec] = ((x, y, z), tuple(q), (vx, vy, vz))
        return send(time_usec, frame_id, child_frame_id, x, y, z, q, vx, vy, vz, *rest)

    rig.autopilot.mav.odometry_send = record
    d = MavlinkFlight(rig.fc_uri, P, odometry=True)
    try:
        assert wait_for(lambda: rig.autopilot.streams.get(mav.MAVLINK_MSG_ID_ODOMETRY) is not None)
        assert wait_for(lambda: rig.autopilot.streams[mav.MAVLINK_MSG_ID_ODOMETRY].interval_s == 0.004)
        d.arm()
        d.command_mode = "setpoint"
        d.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, math.radians(90.0)))  # climb and turn east

        def yawed() -> bool:
            tr = rig.sim.truth()
            return (
                tr.p_WB[2] < -0.8
                and abs(math.degrees(_fast.euler_of(_fast.quat_to_mat(tr.q_WB))[2]) - 90) < 3
            )

        assert wait_for(yawed)
        d.send_setpoint(PoseSetpoint((1.5, 0.0, -1.0), 0.0, math.radians(90.0)))  # then fly north, sideways

        def moving_sample():  # noqa: ANN202
            s = d.read_state()
            m = sent.get(round(s.t_s * 1e6))
            if m is None:
                return None
            v_W = quat_to_rot(np.array(m[1])) @ np.array(m[2])
            return (s, m, v_W) if np.linalg.norm(v_W - np.array(m[2])) > 0.2 else None

        got = wait_value(moving_sample, 30.0)
        assert got is not None, "never saw a moving, yawed ODOMETRY state"
        s, (p, q, v_body), v_W = got
        f32 = lambda xs: np.array(xs, dtype=np.float32).astype(float)  # noqa: E731  as on the wire
        q_unit = f32(q) / np.linalg.norm(f32(q))
        assert s.p_WB == pytest.approx(tuple(f32(p)), rel=0, abs=1e-12)
        assert s.q_WB == pytest.approx(tuple(q_unit), rel=0, abs=1e-12)
        v_expect = quat_to_rot(q_unit) @ f32(v_body)  # NED, rotated back from the body frame
        assert s.v_WB == pytest.approx(tuple(v_expect), rel=0, abs=1e-12)
        assert math.dist(s.v_WB, v_body) > 0.2  # unrotated, it would be this far off
        assert len(d.state_rx) > 100
    finally:
        d.close()


def test_sitl_on_a_taken_port_fails_and_closes_its_socket(rig):
    """Closed when bind fails, not left to the garbage collector (which warns about it)."""
    import gc
    import warnings

    taken = SitlConfig(mavlink_bind=("127.0.0.1", rig.autopilot.port))
    gc.collect()  # earlier tests' garbage is not this test's business
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        for _ in range(3):
            with pytest.raises(OSError):
                SitlRig(P, taken)
        gc.collect()
    assert not [w for w in caught if "socket" in str(w.message)], [str(w.message) for w in caught]


def test_a_starved_sitl_slows_its_clock_instead_of_flying_open_loop():
    """A stall of the autopilot's thread (here: a second, faked by moving its wall-clock origin):
    the physics catches up by at most ``max_lag_s``, the rest of the second is given up."""
    r = SitlRig(P, SitlConfig(mavlink_bind=("127.0.0.1", 0)))  # not started: ticked by hand
    try:
        ap = r.autopilot
        ap._t0_wall, ap._t0_sim = time.perf_counter(), r.sim.t
        ap._tick(time.monotonic())
        t0 = r.sim.t
        ap._t0_wall -= 1.0  # the thread "wakes up" a second late
        ap._tick(time.monotonic())
        dt = r.sim.config.dt_s
        assert r.sim.t - t0 == pytest.approx(ap.max_lag_s, abs=dt)  # not the second
        assert ap.slipped_s >= 1.0 - ap.max_lag_s - dt  # given up (and however long the tick took)
    finally:
        r.stop()
