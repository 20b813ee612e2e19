"""Driver benchmarks: the arm bus through the servo emulator, the MAVLink link through the SITL
autopilot. Each peer runs in its own process (as the real devices are other processors), so the
figures include the pty / UDP hop and no GIL sharing with the driver."""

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
    return rows
