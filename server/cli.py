"""The ``pliant`` command line. Subcommands grow with the product."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from control.errors import ParamsError


def _cmd_params(args: argparse.Namespace) -> int:
    from control.allocation import hover_rotor_speed, max_thrust_N
    from control.battery import flight_time_min
    from control.delta import on_axis_height_range
    from control.params import default_params, default_params_text, load_params

    if args.action == "default":
        sys.stdout.write(default_params_text())
        return 0
    try:
        p = load_params(args.file) if args.file else default_params()
    except ParamsError as exc:
        print(f"error: {exc}", file=sys.stderr)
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


def _cmd_experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from control.params import default_params, load_params
    from server.experiments import run_experiment

    try:
        p = load_params(args.params) if args.params else default_params()
    except ParamsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _, text = run_experiment(args.name, p, args, Path(args.out))
    print(text)
    return 0


def _cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from server.app import create_app, install_log_redaction
    from server.settings import Settings

    overrides = {k: v for k, v in vars(args).items() if k in Settings.model_fields and v is not None}
    overrides["announce_stop"] = True
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        e = exc.errors()[0]
        print(f"error: {'.'.join(map(str, e['loc']))}: {e['msg']}", file=sys.stderr)
        return 2
    token, generated = settings.resolved_token()
    try:
        app = create_app(settings, token)
    except ParamsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    install_log_redaction()
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        access_log=False,
        ws_max_size=settings.max_message_bytes,
        ws_per_message_deflate=False,  # state JSON is small and viser frames are zstd already: deflate only burns CPU
        lifespan="on",
    )
    server = uvicorn.Server(config)

    # Print the one URL once the socket is bound (the port may be 0 = any free port).
    orig_startup = server.startup

    async def startup(sockets=None):  # noqa: ANN001, ANN202
        await orig_startup(sockets)
        port = settings.port
        for srv in getattr(server, "servers", []):
            for sock in srv.sockets:
                port = sock.getsockname()[1]
        host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
        print(
            f"pliant: {settings.backend} backend, control loop {settings.control_rate_hz:.0f} Hz", flush=True
        )
        print(f"pliant: open http://{host}:{port}/?token={token}", flush=True)
        print(
            f"pliant: viewers (watch only) use the same address with token={app.state.tokens.viewer}",
            flush=True,
        )
        if not generated:
            print("pliant: token from PLIANT_TOKEN", flush=True)

    server.startup = startup  # type: ignore[method-assign]
    server.run()
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from server.recorder import RecordError, export_csv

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


def _cmd_replay(args: argparse.Namespace) -> int:
    from pathlib import Path

    from web.replay import replay

    if not Path(args.file).is_file():
        print(f"error: no such record: {args.file}", file=sys.stderr)
        return 2
    try:
        return replay(args.file, port=args.port, seconds=args.seconds)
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
        choices=["show", "check", "default"],
        nargs="?",
        default="show",
        help="show a summary (default), check a file, or print the default file",
    )
    sp.add_argument("file", nargs="?", help="a parameter TOML file (default: the shipped one)")
    sp.set_defaults(func=_cmd_params)
    from server.experiments import EXPERIMENTS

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
    ss.add_argument("--host", help="bind address (default 127.0.0.1)")
    ss.add_argument("--port", type=int, help="HTTP port (default 8000; 0 = any free port)")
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
    ss.add_argument("--sim-surface-x", dest="sim_surface_x_m", help="wall ahead at this x (m), or 'none'")
    ss.add_argument(
        "--record-dir", dest="record_dir", help="flight records directory (default ./records; '' = off)"
    )
    ss.set_defaults(func=_cmd_serve)
    sx = sub.add_parser("export", help="export a flight record (MCAP) as plain CSV tables, one per topic")
    sx.add_argument("file", help="a .mcap flight record (records/pliant-*.mcap)")
    sx.add_argument("--csv", action="store_true", default=True, help="CSV tables (the only format)")
    sx.add_argument("--out", metavar="DIR", help="output directory (default: next to the record)")
    sx.set_defaults(func=_cmd_export)
    sr = sub.add_parser(
        "replay", help="play a flight record into the 3D view with a timeline (loopback only)"
    )
    sr.add_argument("file", help="a .mcap flight record")
    sr.add_argument("--port", type=int, default=0, help="viser port on 127.0.0.1 (default: any free)")
    sr.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    sr.set_defaults(func=_cmd_replay)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "command", None):
        ap.print_help()
        return 0
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
