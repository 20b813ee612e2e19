"""The web front's process: ``python -m pliant.web.front --channel-fd N --listen-fd M``.

Started by the flight core (``pliant serve``), never by hand: it inherits its end of the channel and
the bound listening socket, says hello, takes the core's settings and tokens, and serves the API and
the UI with uvicorn on the inherited socket. When the core's channel closes the front exits (there is
nothing to serve without it); when the front dies the core restarts it.
"""

from __future__ import annotations

import argparse
import gc
import logging
import socket
import sys
from collections.abc import Sequence

import uvicorn

from pliant.server.channel import Channel
from pliant.server.realtime import normal_priority, raise_nice
from pliant.server.settings import Settings
from pliant.web.app import create_app, install_gc_watch, install_log_redaction
from pliant.web.link import CoreLink
from pliant.web.protocol import uvicorn_options

log = logging.getLogger("pliant.front")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="pliant.web.front", description=__doc__)
    ap.add_argument("--channel-fd", type=int, required=True)
    ap.add_argument("--listen-fd", type=int, required=True)
    args = ap.parse_args(argv)
    normal_priority()  # whatever the core got (SCHED_FIFO is not inherited); then its own nice value
    link = CoreLink(Channel.from_fd(args.channel_fd))
    welcome = link.start()
    settings = Settings.model_validate_json(welcome.settings_json)
    # Above ordinary processes, below the gateway and every thread of the flight core: under a
    # CPU-bound neighbour the front's event loop (the operator's requests) stalled for seconds.
    link.priority = raise_nice(settings.front_nice)  # told to the core with Ready (it prints it)
    sock = socket.socket(fileno=args.listen_fd)
    app = create_app(settings, link=link, tls=settings.tls)
    install_log_redaction()
    install_gc_watch()
    config = uvicorn.Config(app, lifespan="on", **uvicorn_options(settings, app.state.admission))
    server = uvicorn.Server(config)
    link.on_close.append(lambda: setattr(server, "should_exit", True))
    # Everything built so far (the modules, the app, the UI's definitions) lives as long as the
    # process: out of the collector's reach, a full collection scans only what came since. The
    # front's longest event-loop stalls under load were full collections (136 ms measured).
    gc.collect()
    gc.freeze()
    server.run(sockets=[sock])
    return 0


if __name__ == "__main__":
    sys.exit(main())
