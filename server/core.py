"""The flight core: everything that flies, in one process that owns every state change.

:class:`FlightCore` holds the backends and their drivers (the simulator is the core's "hardware"),
the controller with its latched kill, the fixed-rate loop, the safety supervisor, the operator
sessions with the deadman, and the recorder. It talks to the web front, and to the teleop gateway
(a second web process that serves only ``/ws/teleop``, so that an operator's teleop never waits
behind the front's HTTP, 3D view and state streams), each through its own
:class:`~pliant.server.channel.Channel`; neither holds robot state of its own.

:func:`run` is ``pliant serve``'s process: it raises the core's priority where permitted, starts the
web front and the teleop gateway as child processes (each inherits its listening socket and its end
of its channel), restarts either if it dies (it reattaches; the core keeps flying, treats the front's
silence as an operator-link loss meanwhile, and the gateway's death ends its sessions: an immediate
hold if one of them held control), and on SIGTERM/SIGINT in flight lands first (bounded by ``shutdown_timeout_s``,
recorded as a ``shutdown_landing`` safety transition), then exits; on the ground it exits at once. A
second signal exits at once without waiting for the landing (with real hardware the autopilot's own
offboard-loss failsafe then takes over).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import msgspec

from pliant.control.delta import home_position
from pliant.control.params import Params
from pliant.server import messages as m
from pliant.server.alerts import AlertLog
from pliant.server.backends import Backends, build_backends
from pliant.server.channel import Channel
from pliant.server.commands import CommandProcessor
from pliant.server.controller import Controller, Phase, Targets
from pliant.server.frontlink import FrontLink, peer_of_id
from pliant.server.inbox import Inbox
from pliant.server.journal import Journal
from pliant.server.loop import ControlLoop, LoopOutputs
from pliant.server.realtime import raise_priority, raise_process_priority, spawn_normal
from pliant.server.recorder import FlightRecorder
from pliant.server.safety import SafetyConfig
from pliant.server.sessions import Sessions
from pliant.server.settings import Settings
from pliant.server.stopping import StopSignals

log = logging.getLogger("pliant.core")


class Interrupt(Protocol):
    """What ends a shutdown landing early (a second signal): ``threading.Event``-like."""

    def is_set(self) -> bool: ...

    def wait(self, timeout_s: float) -> bool: ...


SECRET_SETTINGS = {"token", "viewer_token"}


class FlightCore:
    """The flight side, in whatever process runs it (``pliant serve``'s core process, or a test's)."""

    def __init__(
        self,
        settings: Settings,
        params: Params,
        operator_token: str,
        viewer_token: str,
        backends: Backends | None = None,
        supervise_front: bool = True,
    ) -> None:
        """``supervise_front`` False: the front runs in this process (tests, notebooks), so its
        silence is not an operator-link loss."""
        s = settings
        self.settings = s
        self.params = params
        self._tokens = (operator_token, viewer_token)
        self.backends = be = backends or build_backends(params, s)
        self.sim = be.sim
        start_phase = Phase.IDLE if (s.sim_start_landed or not be.sim_flies) else Phase.FLYING
        self.controller = Controller(params, be.flight, be.arm, Targets(), phase=start_phase)
        self.sessions = Sessions(s.deadman_s)
        self.inbox = Inbox()
        self.recorder = self._open_recorder()
        self.journal = Journal(self.recorder)
        self.link = FrontLink(
            self.controller, self.sessions, self.inbox, self.journal, self.welcome, supervise=supervise_front
        )
        # The teleop gateway: commands and sessions only (no snapshots, not the operator-link clock).
        self.gateway = FrontLink(
            self.controller, self.sessions, self.inbox, self.journal, self.welcome, supervise=False, peer=2
        )
        self._links = {1: self.link, 2: self.gateway}
        for lk in self._links.values():
            lk.route_notice = self._route_notice
            lk.route_answer = self.answer
        self.sessions.on_closed.append(self._session_closed)
        # The alerts: kept here, mirrored by the web front (the gateway shows none)
        self.alerts = AlertLog()
        self.alerts.on_alert.append(lambda a: self.link.push(m.AlertMsg(alert=a)))
        # and in the flight record, as the operator saw them (a replay's alert list is this one)
        self.alerts.on_alert.append(lambda a: self.journal.record("/alert", msgspec.to_builtins(a)))
        self.journal.on_line.append(self.alerts.journal_line)
        self.link.alert_history = self.alerts.history
        self.teleop_port = 0
        self.front_port = 0
        self.processor = CommandProcessor(
            self.controller,
            params,
            s,
            self.sessions,
            protection=lambda: self.supervisor.protection(),
            protection_reason=lambda: self.supervisor.protection_reason(),
            protection_by=lambda: self.supervisor.protection_by(),
            acknowledge=lambda seq, by: self.alerts.acknowledge(seq, self.sessions.who(by)),
            battery_level=lambda: self.alerts.battery_level,
        )
        from pliant.server.supervisor import Supervisor

        self.supervisor = Supervisor(
            self.controller,
            self.sessions,
            SafetyConfig(
                link_hold_s=s.link_hold_s,
                fold_auto_retract=s.fold_auto_retract,
                operator_hold_s=s.operator_hold_s,
                operator_land_s=s.operator_land_s,
                battery_land=s.battery_failsafe == "land",
            ),
            tuple(home_position(params.delta).tolist()),
            self.journal.record,
            self.journal.warn,
            self.link.lost_for,
            battery_level=lambda: self.alerts.battery_level,
        )
        self.loop = ControlLoop(
            params,
            self.controller,
            s.control_rate_hz,
            self.inbox,
            self.processor,
            self.supervisor,
            self.sessions,
            self.journal,
            LoopOutputs(
                publish=self.link.publish,
                answer=self.answer,
                operator_link=self.link.view,
                mission=lambda: self.link.mission,
            ),
            sim=self.sim,
            sim_truth=be.sim_flies,
            devices=be.devices,
            record_rate_hz=s.record_rate_hz,
            record_ground_rate_hz=s.record_ground_rate_hz,
            alerts=self.alerts,
            record_space_min_s=60.0 * s.record_space_min_minutes,
            record_space_refuse=s.record_space_refuse_takeoff,
        )
        for lk in self._links.values():
            lk.protection = self.supervisor.protection
            lk.protection_reason = self.supervisor.protection_reason
            lk.protection_by = self.supervisor.protection_by
        self.started_wall = time.time()
        self.priority = "normal priority"

    def answer(self, cmd: m.Command, o: m.Outcome) -> None:
        """A command's outcome, to the web process that sent it."""
        self._links.get(peer_of_id(cmd.id), self.link).answer(cmd, o)

    def _route_notice(self, msg: m.PageNotice) -> None:
        peer = self.sessions.peer_of(msg.session)
        if peer in self._links:
            self._links[peer].push(msg)

    def _session_closed(self, sid: int) -> None:
        for lk in self._links.values():
            lk.push(m.SessionClosed(session=sid))

    def _open_recorder(self) -> FlightRecorder | None:
        s = self.settings
        if not s.record_dir:
            return None
        rec = FlightRecorder(
            Path(s.record_dir),
            params=self.params,
            file_max_bytes=int(s.record_file_max_mb * 1e6),
            dir_max_bytes=int(s.record_max_mb * 1e6),
        )
        rec.keep_at_head("/params", self._params_record())
        log.info("recording to %s", rec.path)
        return rec

    def _params_record(self) -> dict[str, Any]:
        from dataclasses import asdict

        P = self.params
        p: dict[str, Any] = {
            name: asdict(getattr(P, name))
            for name in ("vehicle", "delta", "stiffness", "folding", "battery", "control", "arm_servo")
        }
        p["mount"] = {"p_BD": P.mount.p_BD.tolist(), "R_BD": P.mount.R_BD.tolist()}
        p["sources"] = P.sources
        # No secret is ever written: the tokens are not recorded, nor a signing key's contents.
        p["settings"] = self.settings.model_dump(mode="json", exclude=SECRET_SETTINGS)
        return p

    def welcome(self) -> m.Welcome:
        return m.Welcome(
            settings_json=self.settings.model_dump_json(exclude=SECRET_SETTINGS),
            operator_token=self._tokens[0],
            viewer_token=self._tokens[1],
            core_pid=os.getpid(),
            started_wall=self.started_wall,
            priority=self.priority,
            teleop_port=self.teleop_port,
            front_port=self.front_port,
        )

    def start(self, rt_priority: int = 0) -> None:
        # Python threads switch every 5 ms by default: a core thread holding the interpreter lock
        # (the recorder encoding, the channel reader) could keep the loop waiting that long.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0002))
        if rt_priority > 0:
            self.loop.on_thread_start = lambda: raise_priority(rt_priority)
        self.loop.start()
        if self.recorder is not None:
            self.recorder._warn = self.journal.warn
        # Everything built so far lives as long as the core: keep it out of the cyclic collector,
        # whose full passes would otherwise walk it while holding the interpreter lock.
        gc.collect()
        gc.freeze()

    def attach(self, chan: Channel) -> None:
        self.link.attach(chan)

    def attach_gateway(self, chan: Channel) -> None:
        self.gateway.attach(chan)

    def stop(self) -> None:
        self.loop.stop()
        self.link.close()
        self.gateway.close()
        self.backends.close()
        if self.recorder is not None:
            with contextlib.suppress(AssertionError):
                self.recorder.record("/state", self.loop.snapshot())  # the last state, whatever the rate
            self.recorder.close()

    # --- shutdown ------------------------------------------------------------------------------

    @property
    def flying(self) -> bool:
        return self.controller.phase in (Phase.TAKEOFF, Phase.FLYING, Phase.LANDING)

    def land_for_shutdown(self, timeout_s: float, interrupted: Interrupt) -> bool:
        """In flight: land (the supervisor records it), wait until down and disarmed. True if landed."""
        if not self.flying:
            return True
        self.supervisor.shutdown_requested = True
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and not interrupted.is_set():
            if not self.flying and not self.controller.flight.read_state().armed:
                self.loop.wait_snapshot(self.loop.snapshot().seq, 1.0)  # a snapshot shows it disarmed
                return True
            interrupted.wait(0.05)
        if self.flying:
            self.journal.warn(
                "shutdown: exiting before the landing finished "
                + ("(second signal)" if interrupted.is_set() else f"(not landed after {timeout_s:.0f} s)")
            )
            return False
        return True


# --- the `pliant serve` process ------------------------------------------------------------------


def bind_listener(host: str, port: int) -> socket.socket:
    """The HTTP listening socket, bound here so its port is stable across front restarts."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(512)  # not inheritable: spawn_normal passes it to its own web process only
    return sock


class FrontProcess:
    """A web process (the front, or the teleop gateway) as a child; restarted with a back-off when
    it dies. ``attach`` gives the core its end of each new channel."""

    def __init__(
        self,
        core: FlightCore,
        argv: Sequence[str],
        listener: socket.socket,
        attach: Any = None,
        name: str = "web front",
    ) -> None:
        self.core = core
        self.name = name
        self._attach = attach or core.attach
        self.argv = list(argv)
        self.listener = listener
        self.pid = 0
        self.returncode: int | None = None
        self.starts = 0
        self._started_at = 0.0
        self.first_backoff_s = core.settings.front_restart_s
        self.backoff_s = self.first_backoff_s

    def spawn(self) -> None:
        core_end, front_end = Channel.pair()
        fd, lfd = front_end.fileno(), self.listener.fileno()
        self._attach(core_end)
        self.pid = spawn_normal([*self.argv, "--channel-fd", str(fd), "--listen-fd", str(lfd)], (fd, lfd))
        self.returncode = None
        front_end.sock.close()  # the child has its copy
        self.starts += 1
        self._started_at = time.monotonic()

    def exited(self) -> int | None:
        """The front's exit code once it has exited (reaped here), else None."""
        if self.returncode is None and self.pid:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                return -1
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def next_delay(self) -> float:
        """Back-off before a restart: doubles up to 10 s, resets after a minute of uptime."""
        if time.monotonic() - self._started_at > 60.0:
            self.backoff_s = self.first_backoff_s
        d = self.backoff_s
        self.backoff_s = max(d, min(10.0, self.backoff_s * 2))
        return d

    def stop(self, timeout_s: float = 5.0) -> None:
        if not self.pid or self.exited() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGTERM)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end and self.exited() is None:
            time.sleep(0.02)
        if self.exited() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, signal.SIGKILL)
            while self.exited() is None:
                time.sleep(0.02)


def run(
    settings: Settings,
    params: Params,
    backends: Backends,
    operator_token: str,
    viewer_token: str,
    listener: socket.socket,
    front_argv: Sequence[str],
    say: Any = print,
    scheme: str = "http",
    banner: Sequence[str] = (),
    token_in_url: bool = True,
    addresses: Sequence[str] = (),
    teleop_listener: socket.socket | None = None,
    gateway_argv: Sequence[str] = (),
    stop: StopSignals | None = None,
) -> int:
    """``pliant serve``: the core in this process, the web front (and, with ``teleop_listener``, the
    teleop gateway) in children. Returns the exit code. ``stop``: the signals, installed by the
    caller as early as it can (else here); one that came before this call is acted on at once."""
    stop = stop or StopSignals().install()
    s = settings
    got = raise_process_priority(s.rt_priority - 1 if s.rt_priority > 1 else s.rt_priority)  # every thread
    core = FlightCore(s, params, operator_token, viewer_token, backends)
    core.priority = got
    core.front_port = int(listener.getsockname()[1])
    if teleop_listener is not None:
        core.teleop_port = int(teleop_listener.getsockname()[1])
    core.start(rt_priority=s.rt_priority)
    say(f"pliant: flight core pid {os.getpid()}: {got}; control loop {s.control_rate_hz:.0f} Hz", flush=True)
    front = FrontProcess(core, front_argv, listener)
    children = [front]
    if teleop_listener is not None:
        children.append(
            FrontProcess(core, gateway_argv, teleop_listener, core.attach_gateway, "teleop gateway")
        )
    for child in children:
        if not stop.requested:  # a stop during start-up: no child to start, only to stop
            child.spawn()
    announced = False
    host, port = listener.getsockname()[:2]
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    try:
        while not stop.requested:
            # the address is printed once both web processes serve
            if (
                not announced
                and core.link.ready.wait(0.05)
                and (len(children) == 1 or core.gateway.ready.is_set())
            ):
                announced = True
                be = core.backends
                what = be.description if s.backend == "hardware" else f"simulator, {s.physics} physics"
                say(
                    f"pliant: {s.backend} backend ({what}), web front pid {front.pid}: {core.link.peer_priority}",
                    flush=True,
                )
                for child in children[1:]:
                    say(f"pliant: {child.name} pid {child.pid} on port {core.teleop_port} (/ws/teleop): "
                        f"{core.gateway.peer_priority}", flush=True)  # fmt: skip
                if token_in_url:
                    say(f"pliant: open {scheme}://{shown}:{port}/?token={operator_token}", flush=True)
                    say(
                        f"pliant: viewers (watch only) use the same address with token={viewer_token}",
                        flush=True,
                    )
                else:  # plain HTTP beyond loopback: the token is never put in a URL
                    say(
                        f"pliant: open {scheme}://{shown}:{port}/ and sign in with the token {operator_token}",
                        flush=True,
                    )
                    say(
                        f"pliant: viewers (watch only) sign in there with the token {viewer_token}",
                        flush=True,
                    )
                if host in ("0.0.0.0", "::"):
                    say(f"pliant: from another machine: {scheme}://<this machine's address>:{port}/ "
                        f"({', '.join(addresses) or 'see ip addr'})", flush=True)  # fmt: skip
                for line in banner:
                    say(line, flush=True)
            for child in children:
                rc = child.exited()
                if rc is None:
                    continue
                delay = child.next_delay()
                core.journal.warn(f"{child.name} exited (code {rc}); restarting it in {delay:.1f} s")
                say(f"pliant: {child.name} exited (code {rc}); restarting in {delay:.1f} s", flush=True)
                if stop.wait(delay):
                    break
                child.spawn()
                if child is front:
                    announced = True  # the URL is the same; say the front is back once it is
                threading.Thread(target=_say_back, args=(core, child, say), daemon=True).start()
            stop.wait(0.1)
        if core.flying:
            # The landing starts now; the copies of this signal that a supervisor forwards (timeout,
            # a shell: the group's and its own) come within the settle time and are the same request.
            core.supervisor.shutdown_requested = True
            time.sleep(s.shutdown_signal_settle_s)
            again = stop.after(stop.count)
            say("pliant: landing before exit (send the signal again to exit at once)", flush=True)
            landed = core.land_for_shutdown(s.shutdown_timeout_s, again)
            say(
                "pliant: landed and disarmed" if landed else "pliant: exiting without a completed landing",
                flush=True,
            )
    finally:
        for child in children:
            child.stop()
        core.stop()
        with contextlib.suppress(OSError):
            listener.close()
            if teleop_listener is not None:
                teleop_listener.close()
        if s.announce_stop:
            say("pliant: stopped cleanly", flush=True)
    return 0


def _say_back(core: FlightCore, child: FrontProcess, say: Any) -> None:
    link = core.link if child.name == "web front" else core.gateway
    if link.ready.wait(30.0):
        say(f"pliant: {child.name} back (pid {child.pid})", flush=True)
