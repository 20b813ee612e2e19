"""Waiting on a condition in tests that talk to threads, processes or devices."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")


def wait_for(pred: Callable[[], object], timeout: float = 5.0, dt: float = 0.01) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` s pass; returns its last truth value."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(dt)
    return bool(pred())


def wait_value(fn: Callable[[], T | None], timeout: float = 5.0, dt: float = 0.01) -> T | None:
    """Poll ``fn`` until it returns something other than None (returned) or ``timeout`` s pass (None)."""
    t_end = time.monotonic() + timeout
    while True:
        v = fn()
        if v is not None or time.monotonic() >= t_end:
            return v
        time.sleep(dt)


@contextlib.contextmanager
def loop_stuck(controller: Any, timeout: float = 30.0) -> Iterator[threading.Event]:
    """The control loop's thread blocked inside its next tick for the ``with`` body (at most
    ``timeout`` s); on entry the loop is already stuck. Yields the event the tick waits on (set on
    exit, and the controller's own ``tick`` put back)."""
    stuck, release = threading.Event(), threading.Event()
    tick = controller.tick

    def stuck_tick(dt: float) -> Any:
        stuck.set()
        release.wait(timeout)
        return tick(dt)

    controller.tick = stuck_tick
    try:
        assert stuck.wait(10), "the control loop never entered its next tick"
        yield release
    finally:
        release.set()
        controller.tick = tick


def wait_closed(ws: Any, timeout: float = 10.0) -> None:
    """Read a websockets (sync) client socket until the server closes it or ``timeout`` s pass."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and ws.close_code is None:
        try:
            ws.recv(timeout=min(1.0, max(0.05, t_end - time.monotonic())))
        except TimeoutError:
            continue
        except Exception:  # noqa: BLE001 - closed
            break
