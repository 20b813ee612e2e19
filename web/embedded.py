"""Run the whole server (web front and flight core) inside one Python process, on threads: for
scripts, notebooks and tests that want the real uvicorn server on loopback. The front still talks to
the core only through the channel; only the process boundary is missing (so no real-time priority
and no isolation: ``pliant serve`` is the product).

    with EmbeddedServer(Settings(port=0), token="...") as srv:
        print(srv.url)        # http://127.0.0.1:<port>
        srv.core.loop         # the flight core, for in-process inspection
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import uvicorn

from pliant.server.settings import Settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class EmbeddedServer:
    def __init__(self, settings: Settings, token: str) -> None:
        from pliant.web.app import create_app

        port = settings.port or free_port()
        self.settings = settings.model_copy(update={"port": port})
        self.token = token
        self.port = port
        self.app = create_app(self.settings, token)
        from pliant.web.protocol import uvicorn_options

        cfg = uvicorn.Config(
            self.app,
            host=self.settings.host,
            port=port,
            **uvicorn_options(self.settings, self.app.state.admission),
        )
        self.server = uvicorn.Server(cfg)
        self.thread = threading.Thread(target=self.server.run, name="pliant-embedded", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.settings.host}:{self.port}"

    def __enter__(self) -> EmbeddedServer:
        self.thread.start()
        t0 = time.monotonic()
        while not self.server.started:
            if time.monotonic() - t0 > 20 or not self.thread.is_alive():
                raise RuntimeError("server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10)

    @property
    def core(self) -> Any:
        """The in-process :class:`~pliant.server.core.FlightCore`."""
        return self.app.state.core

    @property
    def loop(self) -> Any:
        return self.app.state.core.loop
