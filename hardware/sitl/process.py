"""The SITL rig in its own process, with a small remote control for tests and tools.

The real flight controller and servos are other processors; a rig in the server's own process would
share its interpreter lock and answer late whenever the server is busy. :class:`SitlProcess` starts
:class:`pliant.hardware.sitl.rig.SitlRig` in a child process (spawned) and exposes the URIs and a handful
of queries and fault injections over a pipe.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from pliant.hardware.sitl.rig import SitlConfig


def _serve(conn: Any, params_path: str | None, config: SitlConfig) -> None:
    from pliant.control.params import default_params, load_params
    from pliant.hardware.sitl.rig import SitlRig

    sys.setswitchinterval(0.0002)
    params = load_params(params_path) if params_path else default_params()
    rig = SitlRig(params, config).start()
    ap, bus, sim = rig.autopilot, rig.bus, rig.sim

    def truth() -> dict[str, Any]:
        with rig.lock:
            d = asdict(sim.truth())
            d["armed"], d["landed"] = sim.armed, sim.landed
            d["torque_enabled"] = sim.torque_enabled
        return d

    ops: dict[str, Callable[..., Any]] = {
        "truth": truth,
        "servo_get": lambda i, name: bus.servo(i).get(name),
        "servo_alarm": lambda i, kind: bus.servo(i).alarm(kind),
        "servo_reboot": lambda i: bus.servo(i).reboot(),
        "silent": lambda on: setattr(ap, "silent", bool(on)),
        "prearm": lambda ok: setattr(ap, "prearm_ok", bool(ok)),
        "autopilot": lambda: {
            "mode": ap.mode,
            "counters": dict(ap.counters),
            "events": list(ap.events),
            "slipped_s": ap.slipped_s,
        },
    }
    conn.send({"fc": rig.fc_uri, "arm": rig.arm_uri})
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg is None:
                break
            name, args = msg
            try:
                conn.send(("ok", ops[name](*args)))
            except Exception as exc:  # report, keep serving
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        rig.stop()


class SitlProcess:
    """``with SitlProcess() as sitl: sitl.fc_uri, sitl.arm_uri, sitl.truth(), sitl.call(...)``."""

    def __init__(self, config: SitlConfig | None = None, params_path: str | None = None) -> None:
        self.config = config or SitlConfig(mavlink_bind=("127.0.0.1", 0))
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, params_path, self.config), daemon=True)
        self._proc.start()
        if not self._conn.poll(60):
            self._proc.kill()
            raise RuntimeError("the SITL process did not start")
        uris = self._conn.recv()
        self.fc_uri: str = uris["fc"]
        self.arm_uri: str = uris["arm"]

    def call(self, name: str, *args: Any) -> Any:
        self._conn.send((name, args))
        status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def truth(self) -> dict[str, Any]:
        return self.call("truth")

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
