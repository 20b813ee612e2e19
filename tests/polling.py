"""Waiting on a condition in tests that talk to threads, processes or devices."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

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
