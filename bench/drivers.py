"""Driver benchmarks: the arm bus through the servo emulator, the MAVLink link through the SITL
autopilot. Each peer runs in its own process (as the real devices are other processors), so the
figures include the pty / UDP hop and no GIL sharing with the driver.

These are the speed figures the interop and SITL tests do not assert (tests check behaviour only):
bus cycle rates, the wire model's sync-read time, message rates, the kill round trip, how long a
silent autopilot takes to be noticed, and the driver's CPU while a serial device is missing.
``python -m bench.drivers [--quick]`` runs this section alone."""

from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys
import threading
import time

from pliant.control.params import default_params

P = default_params()


def _q(a: list[float], f: float) -> float:
    a = sorted(a)
    return a[min(len(a) - 1, int(f * len(a)))] if a else float("nan")


def arm_bus(wire_timing: bool, return_delay: int, seconds: float) -> dict[str, float]:
    """Free-running bus cycles (one sync write + one sync read of the three servos)."""
    from pliant.hardware.dynamixel import DynamixelArm

    args = [sys.executable, "-m", "pliant.hardware.sitl.dxl_emulator", "--return-delay", str(return_delay)]
    if wire_timing:
        args.append("--wire-timing")
    emu = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        uri = emu.stdout.readline().strip()  # type: ignore[union-attr]
        arm = DynamixelArm(uri.replace("rate_hz=", "x=") + "&rate_hz=2000", P)
        stop = threading.Event()

        def feed() -> None:  # a new goal always waiting: the bus thread never idles
            k = 0
            while not stop.is_set():
                arm.send_joint_targets((0.6 + 0.1 * (k % 2), 0.7, 0.8))
                k += 1
                time.sleep(0.0002)

        t = threading.Thread(target=feed, daemon=True)
        t.start()
        time.sleep(0.5)
        c0, t0 = arm.stats()["cycles"], time.perf_counter()
        time.sleep(seconds)
        c1, t1 = arm.stats()["cycles"], time.perf_counter()
        st = arm.stats()
        stop.set()
        t.join()
        errors = len(arm.errors)
        arm.close()
        return {
            "hz": (c1 - c0) / (t1 - t0),
            "cycle_ms": st["cycle_ms_median"],
            "cpu_us": st["cpu_us_median"],
            "errors": errors,
        }
    finally:
        emu.stdin.close()  # type: ignore[union-attr]
        emu.wait(5)


def sdk_sync_read(return_delay: int, n: int) -> dict[str, float]:
    """The unmodified SDK's GroupSyncRead of three present positions through the emulator's 1 Mbps
    wire model (another process): what the wire model makes a real bus cost, SDK overhead included."""
    import dynamixel_sdk as sdk

    args = [sys.executable, "-m", "pliant.hardware.sitl.dxl_emulator", "--wire-timing"]
    emu = subprocess.Popen(
        [*args, "--return-delay", str(return_delay)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        uri = emu.stdout.readline().strip()  # type: ignore[union-attr]
        device = uri.removeprefix("dynamixel://").split("?", 1)[0]
        port = sdk.PortHandler(device)
        port.openPort()
        port.setBaudRate(1_000_000)
        read = sdk.GroupSyncRead(port, sdk.PacketHandler(2.0), 132, 4)
        for i in (1, 2, 3):
            read.addParam(i)
        times, errors = [], 0
        for _ in range(n):
            t0 = time.perf_counter()
            ok = read.txRxPacket() == 0
            times.append(time.perf_counter() - t0)
            errors += not ok
        port.closePort()
        return {"med_ms": _q(times, 0.5) * 1e3, "p99_ms": _q(times, 0.99) * 1e3, "errors": errors}
    finally:
        emu.stdin.close()  # type: ignore[union-attr]
        emu.wait(5)


def _sitl_process(port_q: mp.Queue, stop: mp.Event) -> None:  # type: ignore[type-arg]
    from pliant.hardware.sitl.rig import SitlConfig, SitlRig

    sys.setswitchinterval(0.0002)
    # boot_perf 0: the autopilot's microsecond timestamps are CLOCK_MONOTONIC, shared by both processes.
    rig = SitlRig(P, SitlConfig(mavlink_bind=("127.0.0.1", 0), autopilot={"boot_perf": 0.0})).start()
    port_q.put(rig.fc_uri)
    stop.wait()
    rig.stop()


def mavlink_latency(seconds: float, loop_hz: float = 250.0) -> dict[str, float]:
    """ODOMETRY at 250 Hz from the SITL autopilot (another process): age of the state when the
    driver has it (sent -> published) and when a 250 Hz loop reads it (sent -> loop tick)."""
    from pliant.hardware.mavlink import MavlinkFlight

    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()  # type: ignore[type-arg]
    stop = ctx.Event()
    proc = ctx.Process(target=_sitl_process, args=(q, stop), daemon=True)
    proc.start()
    try:
        uri = q.get(timeout=30)
        fc = MavlinkFlight(uri, P, odometry=True, state_rate_hz=250.0)
        t_end = time.monotonic() + 10
        while fc.read_state().link.value == "lost" and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(1.0)
        fc.state_rx.clear()
        rx0 = fc.counters["rx"]
        ages = []
        period = 1.0 / loop_hz
        t0 = time.perf_counter()
        k = 1
        while time.perf_counter() - t0 < seconds:
            deadline = t0 + k * period
            time.sleep(max(0.0, deadline - time.perf_counter()))
            s = fc.read_state()
            ages.append((time.perf_counter() - s.t_s) * 1e3)
            k += 1
        pub = [(rx - us * 1e-6) * 1e3 for us, rx in fc.state_rx]
        st = fc.stats()
        n_rx = fc.counters["rx"] - rx0
        fc.close()
        return {
            "pub_med": _q(pub, 0.5),
            "pub_p99": _q(pub, 0.99),
            "loop_med": _q(ages, 0.5),
            "loop_p99": _q(ages, 0.99),
            "cpu_us": st["cpu_us_median"],
            "rx_per_s": n_rx / seconds,
        }
    finally:
        stop.set()
        proc.join(10)


def mavlink_link(seconds: float, trials: int) -> dict[str, float]:
    """Against the SITL autopilot in its own process (:class:`SitlProcess`): state messages received
    per second (ATTITUDE_QUATERNION + LOCAL_POSITION_NED, 250 Hz asked for each), the setpoint stream
    the driver keeps up while its caller is quiet, kill -> first COMMAND_ACK of the force-disarm, and
    how long after the autopilot falls silent the driver reports the link lost."""
    from pliant.hardware.backend import LinkStatus, PoseSetpoint
    from pliant.hardware.mavlink import MavlinkFlight
    from pliant.hardware.sitl.process import SitlProcess

    def until(pred, timeout: float = 30.0) -> None:  # noqa: ANN001
        t_end = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > t_end:
                raise RuntimeError("bench: the SITL did not answer")
            time.sleep(0.0005)

    with SitlProcess() as rig:
        fc = MavlinkFlight(rig.fc_uri, P, mode="setpoint")
        try:
            until(lambda: fc.link == LinkStatus.OK and fc.received["COMMAND_ACK"] >= 5)
            time.sleep(0.5)  # the streams run at the rates asked for
            n0, t0 = (
                fc.received["ATTITUDE_QUATERNION"] + fc.received["LOCAL_POSITION_NED"],
                time.perf_counter(),
            )
            sp0 = rig.call("autopilot")["counters"]["setpoints"]
            fc.send_setpoint(PoseSetpoint((0.0, 0.0, -1.0), 0.0, 0.0))  # once: the driver streams it
            time.sleep(seconds)
            dt = time.perf_counter() - t0
            state_hz = (fc.received["ATTITUDE_QUATERNION"] + fc.received["LOCAL_POSITION_NED"] - n0) / dt
            setpoint_hz = (rig.call("autopilot")["counters"]["setpoints"] - sp0) / dt
            kill = []
            for _ in range(trials):
                acks = fc.received["COMMAND_ACK"]
                t0 = time.perf_counter()
                fc.kill()  # three force-disarms, sent by the owner thread without waiting
                until(lambda: fc.received["COMMAND_ACK"] > acks)  # noqa: B023
                kill.append(time.perf_counter() - t0)
                until(lambda: fc.received["COMMAND_ACK"] >= acks + 3)  # noqa: B023
            lost = []
            for _ in range(trials):
                rig.call("silent", True)
                t0 = time.perf_counter()
                until(lambda: fc.link == LinkStatus.LOST)
                lost.append(time.perf_counter() - t0)
                rig.call("silent", False)
                until(lambda: fc.link == LinkStatus.OK)
            timeout_s = fc.heartbeat_timeout_s
        finally:
            fc.close()
    return {
        "state_hz": state_hz,
        "setpoint_hz": setpoint_hz,
        "kill_med_ms": _q(kill, 0.5) * 1e3,
        "kill_p99_ms": _q(kill, 0.99) * 1e3,
        "lost_med_s": _q(lost, 0.5),
        "lost_max_s": max(lost),
        "timeout_s": timeout_s,
        "trials": trials,
    }


def reconnect_cpu(seconds: float) -> float:
    """CPU of the owner thread's reconnect loop while the serial device is missing, ms per s."""
    from pliant.hardware.mavlink import MavlinkFlight

    fc = MavlinkFlight("serial:///dev/pliant-bench-missing:921600", P, start=False)
    cpu: list[float] = []

    def loop() -> None:
        c0 = time.thread_time()
        fc._reconnect()  # what the owner thread runs until the device comes back (or close())
        cpu.append(time.thread_time() - c0)

    t = threading.Thread(target=loop)
    t0 = time.perf_counter()
    t.start()
    time.sleep(seconds)
    fc.close()
    t.join()
    return cpu[0] / (time.perf_counter() - t0) * 1e3


def bench_drivers(quick: bool) -> list[tuple[str, str, str, str]]:
    s = 1.5 if quick else 5.0
    rows = []
    for wire, rdt, note in (
        (True, 0, "physical limit ≈ 1.1 kHz (0.91 ms) at Return Delay 0"),
        (True, 250, "physical limit ≈ 415 Hz (2.41 ms) at the factory 500 µs Return Delay"),
        (False, 0, "no wire model: the driver + SDK + pty overhead alone"),
    ):
        r = arm_bus(wire, rdt, s)
        label = f"arm bus cycles, emulator {'1 Mbps wire model' if wire else 'instant'}, Return Delay {2 * rdt} µs"
        rows.append(
            (
                label,
                f"{r['hz']:.0f} Hz ({r['cycle_ms']:.2f} ms)",
                "",
                note + (f"; {r['errors']} bus errors" if r["errors"] else ""),
            )
        )
        if wire and rdt == 0:
            rows.append(
                (
                    "arm driver CPU per bus cycle (bus thread)",
                    f"{r['cpu_us']:.0f} µs",
                    "",
                    "sleeps in select() until a reply starts; busy only within a packet",
                )
            )
    for rdt, model in ((0, "0.62 ms"), (250, "2.12 ms")):
        r = sdk_sync_read(rdt, 200 if quick else 1000)
        rows.append(
            (
                f"dynamixel-sdk GroupSyncRead ×3 through the 1 Mbps wire model, Return Delay {2 * rdt} µs",
                f"{r['med_ms']:.2f} ms",
                f"{r['p99_ms']:.2f} ms",
                f"wire model {model} (17 B request + 3 × 15 B status, 10 µs/B, + 3 × Return Delay)"
                + (f"; {r['errors']} failed reads" if r["errors"] else ""),
            )
        )
    m = mavlink_latency(s)
    rows.append(
        (
            "MAVLink state, autopilot send → driver publishes",
            f"{m['pub_med']:.2f} ms",
            f"{m['pub_p99']:.2f} ms",
            "ODOMETRY at 250 Hz over UDP, autopilot in another process",
        )
    )
    rows.append(
        (
            "MAVLink state, autopilot send → 250 Hz loop reads it",
            f"{m['loop_med']:.2f} ms",
            f"{m['loop_p99']:.2f} ms",
            "adds the loop's sampling (≤ 4 ms period)",
        )
    )
    rows.append(
        (
            "MAVLink driver CPU per wake-up (owner thread)",
            f"{m['cpu_us']:.0f} µs",
            "",
            f"{m['rx_per_s']:.0f} messages/s received",
        )
    )
    k = mavlink_link(s, 3 if quick else 10)
    rows += [
        (
            "MAVLink state messages received (ATTITUDE_QUATERNION + LOCAL_POSITION_NED at 250 Hz each)",
            f"{k['state_hz']:.0f} /s",
            "",
            "500 /s asked for with SET_MESSAGE_INTERVAL",
        ),
        (
            "setpoint stream while the caller is quiet (SET_POSITION_TARGET_LOCAL_NED at the autopilot)",
            f"{k['setpoint_hz']:.1f} Hz",
            "",
            "50 Hz asked for; PX4 offboard needs > 2 Hz",
        ),
        (
            "kill → first force-disarm COMMAND_ACK back at the driver",
            f"{k['kill_med_ms']:.2f} ms",
            f"{k['kill_p99_ms']:.2f} ms",
            f"round trip through the autopilot process, {k['trials']} kills",
        ),
        (
            "autopilot falls silent → driver reports the link lost",
            f"{k['lost_med_s']:.2f} s",
            f"{k['lost_max_s']:.2f} s (max)",
            f"silenced just after a heartbeat (the link had just come back): the worst case, the"
            f" {k['timeout_s']:g} s heartbeat timeout in full; {k['trials']} trials",
        ),
        (
            "MAVLink driver CPU while its serial device is missing (reconnect loop)",
            f"{reconnect_cpu(s):.2f} ms/s",
            "",
            "one open attempt per second, waiting in between",
        ),
    ]
    return rows


if __name__ == "__main__":
    import argparse

    from bench.run import table

    ap = argparse.ArgumentParser(description="the driver section of make bench")
    ap.add_argument("--quick", action="store_true")
    print(table(bench_drivers(ap.parse_args().quick)))
