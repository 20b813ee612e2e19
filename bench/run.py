"""pliant benchmarks: `make bench` (or `python -m bench.run`).

Each figure is measured in this one run, side by side, and printed as a markdown table; with
``--write`` the table replaces the "latest run" section of docs/benchmarks.md. Single calls are timed
one by one with perf_counter_ns (median and p99 of N samples, after a warm-up); batch figures are
the median and p99 over repeated batches. Speed is never asserted in tests: it is reported here.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pliant.control.delta import forward_kinematics, inverse_kinematics
from pliant.control.params import default_params
from pliant.control.step import ControllerMemory, StepInput, control_step

ROOT = Path(__file__).resolve().parents[1]
MARK_BEGIN = "<!-- bench:begin -->"
MARK_END = "<!-- bench:end -->"


def per_call(fn: Callable[[], object], n: int, warmup: int = 200) -> tuple[float, float]:
    """(median, p99) of single-call times in microseconds."""
    for _ in range(warmup):
        fn()
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        fn()
        samples.append(clock() - t0)
    samples.sort()
    return samples[len(samples) // 2] / 1e3, samples[int(len(samples) * 0.99)] / 1e3


def per_batch(fn: Callable[[], object], reps: int) -> tuple[float, float]:
    """(median, p99) of batch times in seconds."""
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return statistics.median(ts), ts[min(len(ts) - 1, int(len(ts) * 0.99))]


def plain_numpy_ik(p: np.ndarray, g) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Reference: the same IK written the straightforward numpy way (for the side-by-side ratio)."""
    out = []
    for phi in g.leg_angles:
        c, s = math.cos(phi), math.sin(phi)
        R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        q = p @ R.T
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        ld2 = x**2 + (np.sqrt(g.l_m**2 - x**2) + 2 * g.l_e) ** 2
        E = 2 * g.l_p * (g.r_DE - y)
        F = -2 * z * g.l_p
        G = x**2 + y**2 + z**2 + g.r_DE**2 + g.l_p**2 - 2 * y * g.r_DE - ld2
        th = 2 * np.arctan2(G + E, np.sqrt(E**2 + F**2 - G**2) - F)
        out.append(np.where(th > np.pi, th - 2 * np.pi, th))
    return np.stack(out, axis=1)


def bench_control(quick: bool) -> list[tuple[str, str, str, str]]:
    P = default_params()
    g = P.delta
    n = 3000 if quick else 20000
    rows = []
    # Machine-speed reference: the same CPython snippet gives ~0.9 us on a quiet machine of this
    # kind; a larger figure means the shared machine was busy during this run.
    med, p99 = per_call(lambda: sum(range(100)), n)
    rows.append(
        (
            "calibration: `sum(range(100))` in CPython",
            f"{med:.2f} µs",
            f"{p99:.2f} µs",
            "machine speed reference",
        )
    )
    rng = np.random.default_rng(0)
    # Points of the workspace, from FK of random angles inside the limits.
    th = rng.uniform(g.theta_min + 0.05, g.theta_max - 0.05, size=(2000, 3))
    pts = np.array([forward_kinematics(t, g).p_DE for t in th])
    i = [0]

    def ik_one() -> object:
        i[0] = (i[0] + 1) % len(pts)
        return inverse_kinematics(pts[i[0]], g)

    def fk_one() -> object:
        i[0] = (i[0] + 1) % len(th)
        return forward_kinematics(th[i[0]], g)

    med, p99 = per_call(ik_one, n)
    rows.append(
        (
            "IK, one call (`inverse_kinematics`, shape (3,))",
            f"{med:.2f} µs",
            f"{p99:.2f} µs",
            "≤ 10 µs",
        )
    )
    med, p99 = per_call(fk_one, n)
    rows.append(
        (
            "FK, one call (`forward_kinematics`, exact closure)",
            f"{med:.2f} µs",
            f"{p99:.2f} µs",
            "≤ 50 µs",
        )
    )

    N = 100_000
    big = pts[rng.integers(0, len(pts), N)] + rng.normal(0, 1e-4, (N, 3))
    reps = 5 if quick else 30
    ours_med, ours_p99 = per_batch(lambda: inverse_kinematics(big, g), reps)
    ref_med, ref_p99 = per_batch(lambda: plain_numpy_ik(big, g), reps)
    rows.append(
        (
            f"batch IK, {N:,} points (ours)",
            f"{N / ours_med / 1e6:.2f} M pts/s",
            f"{N / ours_p99 / 1e6:.2f} M pts/s",
            "≥ 5 M pts/s",
        )
    )
    rows.append(
        (
            f"batch IK, {N:,} points (plain numpy, same run)",
            f"{N / ref_med / 1e6:.2f} M pts/s",
            f"{N / ref_p99 / 1e6:.2f} M pts/s",
            f"ratio ours/plain {ref_med / ours_med:.2f}×",
        )
    )

    # Full control step: pose + allocation + coupling + IK + folding monitor, on a realistic input
    # sequence: a body oscillating around its reference at 250 Hz, the arm measured (quantised, as
    # the servos report it) where it was last commanded, a contact force that comes and goes.
    inputs = []
    dt = 0.004
    prev_theta = tuple(inverse_kinematics([0.0, 0.0, 0.13], g).theta.tolist())
    mem0 = ControllerMemory()
    for k in range(2000):
        t = k * dt
        e = 0.03 * np.array([math.sin(1.3 * t), math.sin(0.9 * t + 1), 0.5 * math.sin(1.7 * t)])
        ang = 0.04 * np.array([math.sin(2.1 * t), math.sin(1.7 * t + 2), math.sin(0.7 * t)])
        q = np.array([1.0, *(0.5 * ang)])
        q /= np.linalg.norm(q)
        e, ang, q = e.tolist(), ang.tolist(), q.tolist()  # the loop passes plain floats
        inp = StepInput(
            (e[0], e[1], -1.0 + e[2]),
            tuple(0.05 * a for a in ang),
            tuple(q),
            tuple(0.5 * a for a in ang),
            prev_theta,
            (0.0, 0.0, -max(0.0, 2.0 * math.sin(0.5 * t))),
            (0.0, 0.0, -1.0),
            0.0,
            0.0,
            (0.0, 0.0, 0.13),
        )  # type: ignore[arg-type]
        out, mem0 = control_step(inp, mem0, P, dt)
        # The servos report what they reached, quantised to their 0.088 deg ticks (the servo lags
        # the command by a tick).
        res = P.arm_servo.resolution
        prev_theta = tuple(round(t / res) * res for t in out.theta_cmd)
        inputs.append(inp)
    mem = [ControllerMemory()]

    def step_one() -> object:
        i[0] = (i[0] + 1) % len(inputs)
        out, mem[0] = control_step(inputs[i[0]], mem[0], P, dt)
        return out

    med, p99 = per_call(step_one, n)
    rows.append(
        (
            "full control step (pose + allocation + coupling + IK + folding)",
            f"{med:.1f} µs",
            f"{p99:.1f} µs",
            "≤ 100 µs median",
        )
    )
    return rows


def naive_numpy_rigid_body_step() -> Callable[[], object]:
    """The reference the issue quotes (~34 us on a quiet machine): one numpy Euler step with a
    Rodrigues rotation update and np.cross, written the straightforward way."""
    st = {"p": np.zeros(3), "v": np.zeros(3), "R": np.eye(3), "w": np.array([0.1, 0.2, 0.3])}
    J = np.diag([0.025, 0.03, 0.045])
    Ji = np.linalg.inv(J)
    f = np.array([0.0, 0.0, -19.6])
    g = np.array([0.0, 0.0, 9.81])

    def step(dt: float = 0.001) -> object:
        a = st["R"] @ f / 2.0 + g
        st["v"] = st["v"] + a * dt
        st["p"] = st["p"] + st["v"] * dt
        w = st["w"]
        st["w"] = w + Ji @ (-np.cross(w, J @ w)) * dt
        th = np.linalg.norm(st["w"]) * dt
        k = st["w"] / np.linalg.norm(st["w"])
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        st["R"] = st["R"] @ (np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K)
        return st

    return step


def bench_sim(quick: bool) -> list[tuple[str, str, str, str]]:
    from pliant.control.dynamics import step_tuple
    from pliant.hardware.sim import SimConfig, Surface
    from pliant.server.controller import Targets
    from pliant.server.experiments.common import make_rig, run

    P = default_params()
    rows = []
    n = 2000 if quick else 20000
    med, p99 = per_call(naive_numpy_rigid_body_step(), n)
    rows.append(
        (
            "reference: naive numpy rigid-body step (same run)",
            f"{med:.1f} µs",
            f"{p99:.1f} µs",
            "issue quotes ≈34 µs on a quiet machine",
        )
    )
    s0 = ((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 0.3))
    med2, p99b = per_call(lambda: step_tuple(s0, (0.0, 0.0, -19.6), (0.0, 0.0, 0.0), P.vehicle, 0.001), n)
    rows.append(
        (
            "pliant rigid-body step (`pliant.control.dynamics.step_tuple`)",
            f"{med2:.2f} µs",
            f"{p99b:.2f} µs",
            f"{med / med2:.0f}× faster than the naive step",
        )
    )
    seconds = 5.0 if quick else 30.0
    cases = [
        ("still air, arm compensating", SimConfig(seed=0), True),
        ("gusts 1 m/s, arm compensating", SimConfig(seed=0, gust_m_s=1.0), True),
        (
            "pushing on a surface",
            SimConfig(seed=0, surface=Surface((0.318, 0.0, -1.0), (-1.0, 0.0, 0.0))),
            False,
        ),
    ]
    for label, cfg, comp in cases:
        rig = make_rig(P, cfg, Targets(p_DE=(0.0, 0.0, 0.1375), compensate=comp))
        rfs = []
        for _ in range(3):
            run(rig, seconds / 3)
            rfs.append(rig.sim_s / rig.wall_s)
        rtf = rig.real_time_factor
        rows.append(
            (
                f"simulator real-time factor, 1 kHz physics + 250 Hz full controller: {label}",
                f"{rtf:.1f}×",
                f"{min(rfs):.1f}× (worst third)",
                f"target ≥ 20×; ×{med / 34.0:.2f} machine slowdown vs the quoted 34 µs",
            )
        )
    return rows


def table(rows: list[tuple[str, str, str, str]]) -> str:
    out = ["| what | median | p99 | target / note |", "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--write", action="store_true", help="record the table in docs/benchmarks.md")
    ap.add_argument("--only", choices=["twin"], help="run one section only (no --write)")
    args = ap.parse_args(argv)
    header = (
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {platform.machine()}, "
        f"Python {platform.python_version()}, numpy {np.__version__}, "
        f"{__import__('os').cpu_count()} CPUs{' (quick)' if args.quick else ''}."
    )
    from bench.attack import bench_attack
    from bench.core import bench_core
    from bench.drivers import bench_drivers
    from bench.load import bench_load
    from bench.server import bench_server
    from bench.twin import bench_twin

    if args.only == "twin":
        from bench.twin import bench_twin as _bt

        print(header + "\n\n### Digital twin\n\n" + table(_bt(args.quick)))
        return 0
    sections = [
        ("Control core", bench_control(args.quick)),
        ("Simulator", bench_sim(args.quick)),
        (
            "Digital twin (issue 13: the plant of its own, side by side with the tree before it)",
            bench_twin(args.quick),
        ),
        (
            "Server: state stream and channel (`pliant serve`, two processes, real websocket clients)",
            bench_server(args.quick),
        ),
        (
            "Flight core under the web side's worst (one `pliant serve`, scenarios side by side)",
            bench_core(args.quick),
        ),
        (
            "Drivers (peers in their own processes: servo emulator on a pty, SITL autopilot on UDP)",
            bench_drivers(args.quick),
        ),
        (
            "Load (clients in a second process: 20 /ws/state + 20 viser viewers + 200 API req/s)",
            bench_load(args.quick),
        ),
        (
            "Admission: the operator's new requests under issue 32's attacks (attackers in processes "
            "of their own, loopback 127.0.0.2-7; one `pliant serve`, scenarios one after the other)",
            bench_attack(args.quick),
        ),
    ]
    text = header + "\n\n" + "\n\n".join(f"### {name}\n\n{table(rows)}" for name, rows in sections)
    print(text)
    if args.write:
        doc = ROOT / "docs" / "benchmarks.md"
        old = doc.read_text() if doc.exists() else f"# Benchmarks\n\n{MARK_BEGIN}\n{MARK_END}\n"
        if MARK_BEGIN not in old:
            old += f"\n{MARK_BEGIN}\n{MARK_END}\n"
        pre, rest = old.split(MARK_BEGIN, 1)
        post = rest.split(MARK_END, 1)[1]
        doc.write_text(f"{pre}{MARK_BEGIN}\n{text}\n{MARK_END}{post}")
        print(f"\nwritten to {doc.relative_to(ROOT)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
