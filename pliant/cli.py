"""The ``pliant`` command line. Subcommands grow with the product."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pliant.control.errors import ParamsError


def _cmd_params(args: argparse.Namespace) -> int:
    from pliant.control.allocation import hover_rotor_speed, max_thrust_N
    from pliant.control.battery import flight_time_min
    from pliant.control.delta import on_axis_height_range
    from pliant.control.params import default_params, default_params_text, load_params

    if args.action == "default":
        sys.stdout.write(default_params_text())
        return 0
    if args.action == "fit-folding":
        return _fit_folding(args)
    if args.action == "check" and not args.file:
        print("error: give the file to check: pliant params check FILE (`pliant params show` summarises the "
              "shipped defaults)", file=sys.stderr)  # fmt: skip
        return 2
    try:
        p = load_params(args.file) if args.file else default_params()
    except ParamsError as exc:
        for e in exc.errors:  # every problem, one per line
            print(f"error: {e}", file=sys.stderr)
        return 2
    v = p.vehicle
    lo, hi = on_axis_height_range(p.delta)
    kmin, kmax = p.stiffness.k_range
    print(f"parameters: {p.path}")
    print(
        f"  mass {v.mass:.3f} kg, max thrust {max_thrust_N(v) / v.gravity:.2f} kgf, "
        f"thrust/weight {max_thrust_N(v) / v.weight_N:.2f}"
    )
    print(f"  hover main-rotor speed {hover_rotor_speed(v):.0f} rad/s of {v.omega_max:.0f}")
    print(
        f"  arm on-axis reach {lo * 1e3:.1f}-{hi * 1e3:.1f} mm, "
        f"stiffness {kmin:.0f}-{kmax:.0f} N/m over {p.stiffness.z_min * 1e3:.0f}-"
        f"{p.stiffness.z_max * 1e3:.0f} mm"
    )
    print(f"  hover time {flight_time_min(v.mass, p.battery):.1f} min at {v.mass:.2f} kg")
    n_assumed = sum(1 for s in p.sources.values() if s.startswith("assumption"))
    print(f"  {len(p.sources)} values, {n_assumed} of them assumptions (see the file's sources)")
    if args.action == "check":
        print("ok")
    return 0


def _fit_folding(args: argparse.Namespace) -> int:
    import datetime as dt
    import math
    from pathlib import Path

    from pliant.control.errors import InvalidInputError
    from pliant.control.folding_fit import fit_folding_law, law_toml, parse_fold_csv, with_law
    from pliant.control.params import default_params_text, params_from_dict

    if not args.file:
        print(
            "error: give the fold-test data: pliant params fit-folding DATA.csv (docs/folding.md)",
            file=sys.stderr,
        )
        return 2
    data_path = Path(args.file)
    try:
        text = data_path.read_text(encoding="utf-8")
        mdate = dt.datetime.fromtimestamp(data_path.stat().st_mtime, dt.UTC).date().isoformat()
        data = parse_fold_csv(text, default_date=args.date or mdate, default_source=str(data_path))
        if args.date:
            data = type(data)(data.samples, data.source, args.date, data.skipped)
        base = Path(args.params).read_text(encoding="utf-8") if args.params else default_params_text()
        rep = fit_folding_law(data, args.sigmas, args.unmeasured_factor, args.source)
        out_text = with_law(base, law_toml(rep.law, rep))
        import tomllib

        params_from_dict(tomllib.loads(out_text), args.out)  # the written file loads
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (InvalidInputError, ParamsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(out_text, encoding="utf-8")
    law = rep.law
    print(
        f"fitted {rep.folds} folds ({data.skipped} pushes without a fold) from {data.source}, taken {law.data_date}"
    )
    print(
        f"  nodes: {len(law.heights_m)} heights {law.heights_m[0] * 1e3:.0f}-{law.heights_m[-1] * 1e3:.0f} mm x "
        f"{len(law.directions_rad)} directions 0-{math.degrees(law.directions_rad[-1]):.0f} deg off the axis"
    )
    print(
        f"  margin: mean x (1 - k relative SD), k the 95 %-confidence tolerance factor of the {rep.sigmas:g}-sigma "
        f"quantile (pooled k = {rep.k_pooled:.2f}, relative SD {100 * rep.pooled_rel_sd:.1f} %); "
        f"{rep.below_law} of {rep.folds} folds below the law"
    )
    print(
        "  height   "
        + "  ".join(f"{math.degrees(d):>5.0f} deg" for d in law.directions_rad)
        + "   (N, lower mode)"
    )
    for h, rk, ra in zip(law.heights_m, law.knee_force_N, law.ankle_force_N, strict=True):
        cells = "  ".join(
            f"{min(a, b):>5.2f} {'k' if a < b else 'a' if b < a else '='}  "
            for a, b in zip(rk, ra, strict=True)
        )
        print(f"  {h * 1e3:>4.0f} mm  {cells}")
    print(f"wrote {args.out} (outside the measured range: x {law.unmeasured_factor:g}, flagged unmeasured)")
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pliant.control.params import default_params, load_params
    from pliant.server.experiments import run_experiment

    try:
        p = load_params(args.params) if args.params else default_params()
    except ParamsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _, text = run_experiment(args.name, p, args, Path(args.out))
    print(text)
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    # First of all: a SIGTERM or SIGINT from here on is kept and acted on once the core runs (it
    # lands first in flight), whatever start-up is doing when it comes (pliant.server.stopping).
    from pliant.server.stopping import StopSignals

    stop = StopSignals().install()
    import secrets

    from pydantic import ValidationError

    from pliant.control.errors import PliantError
    from pliant.control.params import default_params, load_params
    from pliant.server.backends import build_backends
    from pliant.server.core import bind_listener, run
    from pliant.server.settings import Settings

    overrides = {k: v for k, v in vars(args).items() if k in Settings.model_fields and v is not None}
    overrides["announce_stop"] = True
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        e = exc.errors()[0]
        print(f"error: {'.'.join(map(str, e['loc']))}: {e['msg']}", file=sys.stderr)
        return 2
    from pliant.web.tls import TlsError, check, is_loopback, self_signed

    tls_files = None
    tls_how = ""
    try:
        if settings.tls_cert or settings.tls_key:
            if not (settings.tls_cert and settings.tls_key):
                print("error: --tls-cert and --tls-key go together", file=sys.stderr)
                return 2
            tls_files = check(settings.tls_cert, settings.tls_key)
            tls_how = str(tls_files.cert)
        elif not is_loopback(settings.host) and not settings.insecure_http:
            tls_files = self_signed(settings.tls_dir, settings.host)
            tls_how = (
                "self-signed, created now in " if tls_files.generated else "self-signed, kept in "
            ) + str(tls_files.cert.parent)
            settings = settings.model_copy(
                update={"tls_cert": str(tls_files.cert), "tls_key": str(tls_files.key)}
            )
    except (TlsError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    token, generated = settings.resolved_token()
    viewer = settings.viewer_token or secrets.token_urlsafe(24)
    if viewer == token:
        print("error: the viewer token must differ from the operator token", file=sys.stderr)
        return 2
    try:
        params = load_params(settings.params) if settings.params else default_params()
        if settings.backend == "hardware":
            print(
                f"pliant: opening flight {settings.fc or 'simulator'}, arm {settings.arm or 'simulator'}",
                flush=True,
            )
        backends = build_backends(params, settings)
    except (PliantError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if settings.fc:
        import time

        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and backends.flight.read_state().link.value == "lost":
            if stop.wait(0.05):
                break
        up = backends.flight.read_state().link.value != "lost"
        print(
            "pliant: flight controller link up"
            if up
            else "pliant: no heartbeat from the flight controller yet (the UI shows the link)",
            flush=True,
        )
    try:
        listener = bind_listener(settings.host, settings.port)
    except OSError as exc:
        backends.close()
        print(
            f"error: cannot listen on {settings.host}:{settings.port}: {exc.strerror or exc}", file=sys.stderr
        )
        return 2
    teleop_listener = None
    tport = settings.teleop_port
    if tport is None:
        tport = settings.port + 1 if settings.port else 0
    if tport >= 0:
        try:
            teleop_listener = bind_listener(settings.host, tport)
        except OSError as exc:
            backends.close()
            listener.close()
            print(
                f"error: cannot listen on {settings.host}:{tport} for the teleop gateway "
                f"({exc.strerror or exc}): choose another with --teleop-port, or -1 for none",
                file=sys.stderr,
            )
            return 2
    if not generated:
        print("pliant: token from PLIANT_TOKEN", flush=True)
    from pliant import accel

    banner = [f"pliant: {accel.describe()}"]
    if tls_files is not None:
        banner.append(f"pliant: TLS certificate SHA-256 fingerprint {tls_files.fingerprint} ({tls_how})")
        banner.append(
            "pliant: check that your browser shows this fingerprint before you accept the certificate"
        )
    insecure = tls_files is None and not is_loopback(settings.host)
    if insecure:
        print(
            f"pliant: WARNING: listening on {settings.host} over plain HTTP (--insecure-http): anyone on the "
            "network can read the token and fly the robot; give a certificate (--tls-cert/--tls-key) or drop "
            "--insecure-http for a self-signed one",
            flush=True,
        )
    # The composition root: the flight core runs here, the web front in its own process.
    return run(
        settings,
        params,
        backends,
        token,
        viewer,
        listener,
        [sys.executable, "-m", "pliant.web.front"],
        teleop_listener=teleop_listener,
        gateway_argv=[sys.executable, "-m", "pliant.web.gateway"],
        scheme="https" if tls_files is not None else "http",
        banner=banner,
        token_in_url=not insecure,
        addresses=_external_addresses(settings.host),
        stop=stop,
    )


def _external_addresses(host: str) -> list[str]:
    """This machine's non-loopback addresses, for the operator connecting from elsewhere."""
    import ipaddress

    from pliant.web.tls import local_names_and_addresses

    if host not in ("0.0.0.0", "::"):
        return []
    _, addrs = local_names_and_addresses(host)
    return [a for a in addrs if not ipaddress.ip_address(a).is_loopback][:4]


def _cmd_sitl(args: argparse.Namespace) -> int:
    import os
    import signal
    import threading

    from pliant.control.errors import PliantError
    from pliant.control.params import default_params, load_params
    from pliant.hardware.sitl.rig import SitlConfig, SitlRig

    faults = [_parse_fault(f) for f in args.fault]  # before anything starts
    physics = args.physics or os.environ.get("PLIANT_PHYSICS", "builtin")
    if physics not in ("builtin", "mujoco"):
        print(f"error: physics must be builtin or mujoco, got {physics!r} (PLIANT_PHYSICS)", file=sys.stderr)
        return 2
    try:
        p = load_params(args.params) if args.params else default_params()
        key = None
        if args.signing_key:
            from pliant.hardware.mavlink import load_signing_key

            key = load_signing_key(args.signing_key)
        outs = tuple(_host_port(o) for o in args.mavlink_out)
        cfg = SitlConfig(
            seed=args.seed,
            gust_m_s=args.gust,
            mavlink_bind=_host_port(args.mavlink),
            mavlink_outs=outs,
            signing_key=key,
            servo_baud_register=1 if args.factory_servos else 3,
            return_delay=250 if args.factory_servos else 0,
            wire_timing=not args.no_wire_timing,
            physics=physics,
        )
        rig = SitlRig(p, cfg).start()
    except (PliantError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fc, arm = rig.fc_uri, rig.arm_uri
    if args.factory_servos:
        arm = arm.replace("baud=1000000", "baud=57600")
    print(f"pliant sitl: flight controller  {fc}", flush=True)
    print(f"pliant sitl: arm servos         {arm}", flush=True)
    print(f"pliant sitl: fly it with        pliant serve --fc {fc} --arm '{arm}'", flush=True)
    print(f"pliant sitl: plant              {physics} physics", flush=True)
    for o in outs:
        print(
            f"pliant sitl: also sending MAVLink to {o[0]}:{o[1]} (a ground station listening there)",
            flush=True,
        )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    t0 = rig.sim.t
    pending = sorted(faults, key=lambda f: f[2])
    try:
        while not stop.wait(0.05):
            t = rig.sim.t - t0
            while pending and pending[0][2] <= t:
                kind, dxl_id, _, arg = pending.pop(0)
                _inject(rig, kind, dxl_id, arg)
                print(f"pliant sitl: t={t:.1f} s injected {kind} on servo {dxl_id}", flush=True)
            if args.seconds is not None and t >= args.seconds:
                break
    finally:
        rig.stop()
        print("pliant sitl: stopped", flush=True)
    return 0


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise ValueError(f"expected host:port, got {text!r}") from None


_FAULTS = ("overload", "overheating", "voltage", "missing", "late")


def _parse_fault(text: str) -> tuple[str, int, float, float]:
    """KIND:ID@T[:ARG], e.g. overload:2@10 or late:1@5:0.05 (a 50 ms late reply)."""
    try:
        head, _, when = text.partition("@")
        kind, _, sid = head.partition(":")
        t, _, arg = when.partition(":")
        if kind not in _FAULTS:
            raise ValueError
        return kind, int(sid), float(t), float(arg or 0.05)
    except ValueError:
        raise SystemExit(
            f"error: --fault {text!r}: expected KIND:ID@SECONDS, KIND one of {', '.join(_FAULTS)}"
        ) from None


def _inject(rig, kind: str, dxl_id: int, arg: float) -> None:  # noqa: ANN001
    s = rig.bus.servo(dxl_id)
    if kind == "missing":
        s.missing = True
    elif kind == "late":
        s.late_s, s.late_count = arg, 1
    else:
        s.alarm(kind)


def _cmd_arm_setup(args: argparse.Namespace) -> int:
    from pliant.control.errors import PliantError
    from pliant.hardware.dynamixel import arm_setup, parse_arm_uri

    try:
        u = parse_arm_uri(args.uri)
        if args.read:
            from pliant.control.params import default_params, load_params
            from pliant.hardware.dynamixel import DynamixelArm

            p = load_params(args.params) if args.params else default_params()
            arm = DynamixelArm(u, p, start=False)
            arm.open()
            st = arm._state
            arm.close()
            assert st is not None
            for i, th, tk in zip(u.ids, st.theta, arm.cal.ticks_of(st.theta), strict=True):
                print(
                    f"servo {i}: {tk} ticks = {th * 57.29577951308232:.2f} deg with the parameter file's calibration"
                )
            return 0
        arm_setup(u.device, u.ids, baud=u.baud, return_delay=args.return_delay, latency_ms=u.latency_ms)
    except (PliantError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("ok: servos set up (torque is off; `pliant serve --arm ...` turns it on)")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pliant.server.recorder import RecordError, export_csv

    src = Path(args.file)
    if not src.is_file():
        print(f"error: no such record: {src}", file=sys.stderr)
        return 2
    out = Path(args.out or src.with_suffix(""))
    try:
        files = export_csv(src, out)
    except RecordError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not files:
        print(f"error: {src} holds no messages", file=sys.stderr)
        return 2
    for topic, p in sorted(files.items()):
        print(f"{topic}: {p}")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pliant.control.params import default_params, load_params
    from pliant.server.recorder import RecordError, convert_record

    src, dst = Path(args.old), Path(args.new)
    if not src.is_file():
        print(f"error: no such record: {src}", file=sys.stderr)
        return 2
    try:
        params = load_params(args.params) if args.params else default_params()
        n = convert_record(src, dst, params)
    except (RecordError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{dst}: {n} messages of {src}, in Foxglove's schemas ({dst.stat().st_size / 1e6:.2f} MB)")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from pathlib import Path

    if not Path(args.file).is_file():
        print(f"error: no such record: {args.file}", file=sys.stderr)
        return 2
    try:
        if args.viser:
            from pliant.web.replay import replay

            return replay(args.file, port=args.port, seconds=args.seconds)
        from pliant.web.replay_console import replay_console

        return replay_console(args.file, port=args.port, seconds=args.seconds)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="pliant",
        description="Ground control and teleoperation for the overactuated aerial manipulator "
        "with an origami delta arm.",
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sp = sub.add_parser("params", help="show, check or print the robot parameters")
    sp.add_argument(
        "action",
        choices=["show", "check", "default", "fit-folding"],
        nargs="?",
        default="show",
        help="show a summary (default), check a file, print the default file, or fit the folding "
        "monitor's law to fold-test data (fit-folding DATA.csv; docs/folding.md)",
    )
    sp.add_argument(
        "file",
        nargs="?",
        help="a parameter TOML file (default: the shipped one); for fit-folding the data CSV",
    )
    sp.add_argument(
        "--params",
        metavar="FILE",
        help="fit-folding: the parameter file the law goes into (default: the shipped one)",
    )
    sp.add_argument(
        "--out", default="params_folding.toml", metavar="FILE", help="fit-folding: the file to write"
    )
    sp.add_argument(
        "--sigmas",
        type=float,
        default=2.33,
        help="fit-folding: the scatter's quantile (in SDs) the law must stay below, with 95 %% confidence "
        "(default 2.33: 1 %% of the plants)",
    )
    sp.add_argument(
        "--unmeasured-factor",
        type=float,
        default=0.8,
        help="fit-folding: fold forces outside the measured range are scaled by this (<= 1)",
    )
    sp.add_argument("--source", default=None, help="fit-folding: the data's source (default: the CSV's)")
    sp.add_argument(
        "--date", default=None, help="fit-folding: the data's date (default: the CSV's, else its mtime)"
    )
    sp.set_defaults(func=_cmd_params)
    from pliant.server.experiments import EXPERIMENTS

    se = sub.add_parser("experiment", help="reproduce one of the paper's experiments on the simulator")
    esub = se.add_subparsers(dest="name", metavar="NAME", required=True)
    for e in EXPERIMENTS.values():
        ep = esub.add_parser(e.name, help=e.help, description=f"{e.help}. Writes DIR/{e.name}.json and .png.")
        ep.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        ep.add_argument("--out", default="out", metavar="DIR", help="output directory (default ./out)")
        ep.add_argument("--params", metavar="FILE", help="robot parameter file (default: the shipped one)")
        e.add_options(ep)
        ep.set_defaults(func=_cmd_experiment)
    ss = sub.add_parser(
        "serve",
        help="run the onboard server and operator UI",
        description="Run the onboard server and the browser UI. Every option also reads PLIANT_<OPTION> "
        "(e.g. PLIANT_PORT=9000); the token comes from PLIANT_TOKEN or is generated and printed.",
    )
    ss.add_argument("--backend", choices=["sim"], help="backend (default: sim, the built-in simulator)")
    ss.add_argument(
        "--host",
        help="bind address (default 127.0.0.1; beyond loopback the link is HTTPS unless --insecure-http)",
    )
    ss.add_argument("--port", type=int, help="HTTP(S) port (default 8000; 0 = any free port)")
    ss.add_argument(
        "--teleop-port",
        dest="teleop_port",
        type=int,
        help="the teleop gateway's port: /ws/teleop in a process of its own (default: --port + 1; "
        "0 = any free port; -1 = none, teleop on the main port only)",
    )
    ss.add_argument(
        "--tls-cert", dest="tls_cert", metavar="FILE", help="TLS certificate (PEM): serve HTTPS and wss://"
    )
    ss.add_argument("--tls-key", dest="tls_key", metavar="FILE", help="the certificate's private key (PEM)")
    ss.add_argument(
        "--tls-dir",
        dest="tls_dir",
        metavar="DIR",
        help="where the self-signed certificate is made and kept (default ~/.local/state/pliant/tls)",
    )
    ss.add_argument(
        "--insecure-http",
        dest="insecure_http",
        action="store_const",
        const=True,
        help="beyond loopback, serve plain HTTP anyway (warned at every start)",
    )
    ss.add_argument(
        "--rt-priority", dest="rt_priority", type=int, help="flight core SCHED_FIFO priority (0: off)"
    )
    ss.add_argument(
        "--shutdown-timeout-s",
        dest="shutdown_timeout_s",
        type=float,
        help="SIGTERM in flight: land first, waiting at most this long (default 60)",
    )
    ss.add_argument("--params", metavar="FILE", help="robot parameter file (default: the shipped one)")
    ss.add_argument(
        "--control-rate-hz", dest="control_rate_hz", type=float, help="control loop rate (default 250)"
    )
    ss.add_argument(
        "--viser-port", dest="viser_port", type=int, help="viser's loopback port (default: any free)"
    )
    ss.add_argument(
        "--sim-gust", dest="sim_gust_m_s", type=float, help="simulated gusts, m/s RMS (default 0)"
    )
    ss.add_argument("--sim-seed", dest="sim_seed", type=int, help="simulator seed")
    ss.add_argument(
        "--physics",
        choices=["builtin", "mujoco"],
        help="the simulator's plant: builtin (default) or mujoco (the MuJoCo model of the robot); "
        "env PLIANT_PHYSICS",
    )
    ss.add_argument("--sim-surface-x", dest="sim_surface_x_m", help="wall ahead at this x (m), or 'none'")
    ss.add_argument(
        "--record-dir", dest="record_dir", help="flight records directory (default ./records; '' = off)"
    )
    ss.add_argument(
        "--state-dir",
        dest="state_dir",
        help="missions kept across restarts (default ~/.local/state/pliant; '' = in memory only)",
    )
    ss.add_argument(
        "--fc", help="flight controller URI (serial:///dev/ttyACM0:921600, udpin://, udpout://, tcp://)"
    )
    ss.add_argument("--arm", help="arm servo bus URI (dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3)")
    ss.add_argument(
        "--fc-mode",
        dest="fc_mode",
        choices=["actuator", "setpoint"],
        help="actuator (default): pliant runs pose control and allocation; setpoint: the flight controller does",
    )
    ss.add_argument(
        "--fc-signing-key", dest="fc_signing_key", metavar="FILE", help="MAVLink 2 signing key file"
    )
    ss.add_argument(
        "--fc-setpoint-mode",
        dest="fc_setpoint_mode",
        type=int,
        metavar="N",
        help="setpoint mode: custom flight mode to request once setpoints stream (PX4 offboard 6, ArduCopter guided 4)",
    )
    ss.add_argument(
        "--fc-heartbeat-timeout",
        dest="fc_heartbeat_timeout_s",
        type=float,
        help="link lost after (s, default 1.5)",
    )
    ss.set_defaults(func=_cmd_serve)
    st = sub.add_parser(
        "sitl",
        help="software in the loop: the simulator behind a MAVLink autopilot (UDP) and XL-330 servos (pty)",
        description="Run the simulator behind real protocols and print the two URIs for `pliant serve`.",
    )
    st.add_argument("--mavlink", default="127.0.0.1:14550", metavar="HOST:PORT", help="UDP address to bind")
    st.add_argument(
        "--mavlink-out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send to this address (a ground station listening, e.g. MAVSDK udpin://); repeatable",
    )
    st.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (the server needs the same)")
    st.add_argument("--seed", type=int, default=0, help="simulator seed")
    st.add_argument("--gust", type=float, default=0.0, help="gusts, m/s RMS")
    st.add_argument("--params", metavar="FILE", help="robot parameter file (default: the shipped one)")
    st.add_argument(
        "--physics",
        choices=["builtin", "mujoco"],
        help="the plant behind the protocols: builtin or mujoco (the MuJoCo model of the robot); "
        "default: env PLIANT_PHYSICS, else builtin",
    )
    st.add_argument("--no-wire-timing", action="store_true", help="answer at once instead of at 1 Mbps")
    st.add_argument(
        "--factory-servos",
        action="store_true",
        help="servos at factory settings (57600 baud, 500 us return delay)",
    )
    st.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:ID@T",
        help="inject a servo fault at T seconds: overload, overheating, voltage, missing, late (repeatable)",
    )
    st.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    st.set_defaults(func=_cmd_sitl)
    sa = sub.add_parser(
        "arm-setup",
        help="one-time servo setup: baud rate and Return Delay Time 0 (torque off)",
        description="Find the servos at any baud rate, set the URI's baud rate and Return Delay Time, verify. "
        "With --read, print each servo's position for calibrating arm_servo.zero_ticks.",
    )
    sa.add_argument("uri", help="dynamixel:///dev/ttyUSB0?baud=1000000&ids=1,2,3 (the baud rate to set)")
    sa.add_argument("--return-delay", type=int, default=0, help="Return Delay Time in 2 us units (default 0)")
    sa.add_argument("--read", action="store_true", help="only read and print the present positions")
    sa.add_argument("--params", metavar="FILE", help="robot parameter file (for --read)")
    sa.set_defaults(func=_cmd_arm_setup)
    sx = sub.add_parser("export", help="export a flight record (MCAP) as plain CSV tables, one per topic")
    sx.add_argument("file", help="a .mcap flight record (records/pliant-*.mcap)")
    sx.add_argument("--csv", action="store_true", default=True, help="CSV tables (the only format)")
    sx.add_argument("--out", metavar="DIR", help="output directory (default: next to the record)")
    sx.set_defaults(func=_cmd_export)
    sk = sub.add_parser(
        "record", help="flight records: convert one of the first format to Foxglove's schemas"
    )
    ksub = sk.add_subparsers(dest="action", metavar="ACTION", required=True)
    kc = ksub.add_parser(
        "convert",
        help="rewrite a record of the first format (JSON only) in Foxglove's schemas (docs/foxglove.md)",
    )
    kc.add_argument("old", help="a .mcap flight record of the first format")
    kc.add_argument("new", help="the new record's file (must not exist)")
    kc.add_argument(
        "--params", metavar="FILE", help="the parameters of the robot that flew (default: the shipped ones)"
    )
    kc.set_defaults(func=_cmd_record)
    sr = sub.add_parser(
        "replay", help="play a flight record in the operator console, with a timeline (loopback only)"
    )
    sr.add_argument("file", help="a .mcap flight record")
    sr.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free)")
    sr.add_argument("--viser", action="store_true", help="the older replay in viser's own panel instead")
    sr.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    sr.set_defaults(func=_cmd_replay)
    sy = sub.add_parser("safety", help="the safety contract: every safety state, what ends it, how to resume")
    sy.add_argument("action", choices=["table"], help="table: print the contract as docs/safety.md's table")
    sy.set_defaults(func=_cmd_safety)
    sc = sub.add_parser("core", help="the compiled core (mypyc): build it, or show which core runs")
    sc.add_argument(
        "action", choices=["build", "status"], help="build: compile into the venv; status: which core"
    )
    sc.set_defaults(func=_cmd_core)
    return ap


def _cmd_safety(args: argparse.Namespace) -> int:
    from pliant.server.safety import contract_markdown

    print(contract_markdown(), end="")
    return 0


def _cmd_core(args: argparse.Namespace) -> int:
    from pliant import accel

    return accel.cli(args.action)


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "command", None):
        ap.print_help()
        return 0
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
