"""Asking the OS for a raised scheduling priority for the flight core, where it is permitted.

The core's threads share one interpreter lock, so the control loop can only run when whichever core
thread holds the lock gets the CPU: raising only the loop thread would leave it waiting behind a
lock holder that ordinary processes preempt. So every thread of the core process is raised
(:func:`raise_process_priority`: the threads that exist, and the main thread whose policy later
threads inherit), and the loop thread then asks for one step more. The web front is started with
ordinary scheduling (:func:`spawn_normal`, ``posix_spawn``'s scheduler argument); each then asks for a
nice value of its own (:func:`raise_nice`): the front ``front_nice`` (-3 by default: above ordinary
processes), the teleop gateway ``gateway_nice`` (-5: above the front), both below the core, whose
fallback is -10.

Order of preference: ``SCHED_FIFO`` (needs CAP_SYS_NICE or an RLIMIT_RTPRIO), else a negative nice
value, else nothing. Each call returns a sentence saying what it got, printed at start-up.
"""

from __future__ import annotations

import os
import threading


def raise_priority(rt_priority: int, nice: int = -10, tid: int = 0) -> str:
    """Raise thread ``tid``'s priority (0: the calling thread); returns what was obtained."""
    if rt_priority <= 0:
        return "normal priority (real-time priority not requested)"
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is not None and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(tid, fifo, os.sched_param(rt_priority))
            return f"SCHED_FIFO priority {rt_priority}"
        except OSError:
            pass
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) > nice:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        return f"nice {os.getpriority(os.PRIO_PROCESS, tid)} (SCHED_FIFO refused: no CAP_SYS_NICE)"
    except OSError:
        return "normal priority (the OS refused SCHED_FIFO and a negative nice value)"


def raise_process_priority(rt_priority: int, nice: int = -10) -> str:
    """Raise every thread of this process (Linux: /proc/self/task); returns what the main thread got."""
    got = raise_priority(rt_priority, nice)
    try:
        tids = [int(x) for x in os.listdir("/proc/self/task")]
    except OSError:
        tids = []
    for tid in tids:
        if tid != os.getpid():
            raise_priority(rt_priority, nice, tid=tid)
    return got


def raise_nice(nice: int) -> str:
    """This process (every thread that exists, and later ones) at ``nice`` (<= 0) where permitted."""
    if nice >= 0:
        return "normal priority"
    try:
        tids = [int(x) for x in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
    except OSError:
        return "normal priority (the OS refused a negative nice value)"
    return f"nice {os.getpriority(os.PRIO_PROCESS, 0)}"


def normal_priority() -> None:
    """Back to ordinary scheduling (in a child of the core)."""
    try:
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if os.getpriority(os.PRIO_PROCESS, 0) < 0:
            os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass


_spawning = threading.Lock()


def spawn_normal(argv: list[str], pass_fds: tuple[int, ...]) -> int:
    """Start ``argv`` as a child at ordinary priority, in its own process group (a terminal's Ctrl-C
    reaches the core, which stops the child when it is done), inheriting ``pass_fds`` and no other
    descriptor. Returns the pid.

    ``posix_spawn`` passes every inheritable descriptor, so ``pass_fds`` are inheritable only for
    the spawn itself (one spawn at a time), then closed to later children again: the front must not
    hold the teleop gateway's listening socket, nor the gateway the front's (each process holds only
    its own listener; the core keeps both, to hand them to a restarted child)."""
    kw: dict[str, object] = {"setpgroup": 0}
    if hasattr(os, "SCHED_OTHER"):
        kw["scheduler"] = (os.SCHED_OTHER, os.sched_param(0))
    with _spawning:
        for fd in pass_fds:
            os.set_inheritable(fd, True)
        try:
            return os.posix_spawn(argv[0], argv, dict(os.environ), **kw)  # type: ignore[arg-type]
        finally:
            for fd in pass_fds:
                os.set_inheritable(fd, False)
