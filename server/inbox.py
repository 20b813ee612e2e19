"""What the control loop will apply at its next tick: latest-wins target slots and a bounded queue.

* A :class:`~pliant.server.messages.Target` goes into its slot; a newer one in the same slot replaces
  it and the replaced one is answered ``superseded`` (a backlog can never replay stale targets).
* A discrete command goes into a bounded FIFO; when it is full the command is refused at once (503).
* At the tick, anything past its deadline is answered "expired, not applied" and never applied.

Thread-safe: the core's channel reader puts, the loop thread takes.
"""

from __future__ import annotations

import threading
from collections import deque

from pliant.server.messages import Command, Outcome, Target

#: the order slots are applied in within one tick
SLOT_ORDER = ("arm", "ee", "body", "pitch", "yaw")


def expired(cmd: Command, now: float) -> Outcome:
    return Outcome(
        id=cmd.id,
        ok=False,
        status=503,
        message=f"not applied: its deadline passed {1e3 * (now - cmd.deadline):.0f} ms before the flight core "
        "could apply it (the core was busy or stalled); it will never be applied",
    )


def superseded(cmd: Command) -> Outcome:
    return Outcome(id=cmd.id, ok=True, superseded=True, message="superseded by a newer target")


class Inbox:
    def __init__(self, max_commands: int = 64) -> None:
        self._lock = threading.Lock()
        self._slots: dict[str, Target] = {}
        self._queue: deque[Command] = deque()
        self.max_commands = max_commands
        self.superseded = 0
        self.refused = 0

    def put_target(self, t: Target) -> Target | None:
        """Store ``t`` in its slot; returns the target it replaced (to be answered superseded)."""
        with self._lock:
            old = self._slots.get(t.slot)
            self._slots[t.slot] = t
        if old is not None:
            self.superseded += 1
        return old

    def put_command(self, c: Command) -> bool:
        """Queue a discrete command; False when the queue is full (answer it 503)."""
        with self._lock:
            if len(self._queue) >= self.max_commands:
                self.refused += 1
                return False
            self._queue.append(c)
            return True

    def take(self) -> tuple[list[Target], list[Command]]:
        """Everything to apply now: targets in :data:`SLOT_ORDER` (then any other slot), commands in
        arrival order. The caller checks deadlines (:func:`expired`)."""
        with self._lock:
            slots, self._slots = self._slots, {}
            cmds = list(self._queue)
            self._queue.clear()
        order = [slots.pop(k) for k in SLOT_ORDER if k in slots]
        order.extend(slots.values())
        return order, cmds

    def drain(self) -> list[Command]:
        """Everything still waiting (at shutdown: answer it)."""
        targets, cmds = self.take()
        return [*targets, *cmds]
