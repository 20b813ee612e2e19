"""SIGTERM/SIGINT handling of ``pliant serve`` (server/stopping.py): a signal that arrives while the
handler of another runs (a supervisor's forwarded copy) is counted, and nothing deadlocks. Each case
runs in a child interpreter, so a deadlock fails the test instead of hanging the suite."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap

NESTED = """
import os, signal, threading
{setup}
def deliver_second():  # the forwarded copy, arriving while the first one's handler runs
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(1000):  # bytecodes: the nested handler runs between two of them
        pass
{install}
os.kill(os.getpid(), signal.SIGTERM)
{check}
print("done")
"""

STOP_SIGNALS = dict(
    setup="""
from pliant.server.stopping import StopSignals
stop = StopSignals()
class Got(list):
    def append(self, x):
        super().append(x)
        if len(self) == 1:
            deliver_second()
stop._got = Got()
""",
    install="stop.install()",
    check="assert stop.count == 2 and stop.wait(1.0, at_least=2) and stop.after(1).is_set(), stop.count",
)

#: the handler pliant serve had before: an Event set from the handler
EVENT = dict(
    setup="""
signals = threading.Event()
count = [0]
def on_signal(signum, frame):
    count[0] += 1
    if count[0] == 1:
        with signals._cond:  # inside signals.set(), holding the event's lock, the copy arrives
            deliver_second()
            signals._flag = True
    else:
        signals.set()
""",
    install="signal.signal(signal.SIGTERM, on_signal); signal.signal(signal.SIGINT, on_signal)",
    check="assert signals.is_set()",
)


def _run(case: dict[str, str], timeout_s: float) -> subprocess.CompletedProcess[str] | None:
    code = textwrap.dedent(NESTED.format(**case))
    p = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        out, err = p.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)  # deadlocked: SIGTERM would only be counted, if at all
        p.communicate()
        return None
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def test_stopping_a_signal_inside_another_ones_handler_is_counted_without_a_deadlock():
    r = _run(STOP_SIGNALS, 60.0)
    assert r is not None, "deadlocked"
    assert r.returncode == 0 and "done" in r.stdout, r.stderr


def test_stopping_the_event_the_handler_used_to_set_deadlocks_on_that_signal():
    """The cause of the lost stop: Event.set() from a handler, re-entered by a nested handler,
    waits forever for the lock the outer one holds on the same thread."""
    assert _run(EVENT, 5.0) is None  # a child that finishes does so in well under a second
