"""Lockstep waits: gather exactly one message per finger for a given tick.

Messages for a later tick (within ``horizon``) are kept for later; duplicates, unknown
fingers and ticks beyond the horizon are rejected and counted. Older ticks are dropped —
counted as rejected where every tick is consumed (``count_stale``), silently where the
reader samples a subset of ticks (the coordinator reads every 5th encoder reading).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from operator import attrgetter
from typing import Any

from qddhand.services.shell.bus import Inbox


class TickCollector:
    def __init__(
        self,
        inbox: Inbox,
        fingers: Sequence[int],
        horizon: int = 50,
        count_stale: bool = True,
        source_of: Mapping[int, str] | None = None,
        *,
        first_timeout_s: float | None = None,
        finger_of: Callable[[Any], int] = attrgetter("finger"),
    ) -> None:
        """``source_of`` maps a finger to the service that sends its messages, so a wait
        fails only when the sender of a still-missing message vanishes.
        ``first_timeout_s``: a longer timeout for the very first message (a reader whose
        first input comes after physics' start barrier). ``finger_of``: the finger a
        message is for (:meth:`~qddhand.services.shell.node.Input.finger_of`)."""
        self.inbox = inbox
        self.source_of = source_of
        self.index = {f: i for i, f in enumerate(fingers)}
        self.n = len(fingers)
        self.horizon = horizon
        self.count_stale = count_stale
        self.pending: dict[int, list[Any]] = {}
        self._first_timeout_s = first_timeout_s
        self.finger_of = finger_of

    def collect(self, tick: int) -> list[Any]:
        """Block until every finger's message of ``tick`` is in; returns them in finger order."""
        slot = self.pending.pop(tick, None) or [None] * self.n
        get, index, bus = self.inbox.get, self.index, self.inbox.bus
        missing = slot.count(None)
        while missing:
            if self.source_of is not None:
                self.inbox.waiting_for = frozenset(
                    self.source_of[f] for f, i in index.items() if slot[i] is None
                )
            if self._first_timeout_s is None:
                msg = get()
            else:
                msg, self._first_timeout_s = get(self._first_timeout_s), None
                self.inbox.timeout_s = bus.cfg.timeout_s
            finger = self.finger_of(msg)
            i = index.get(finger)
            t = msg.tick
            if i is None:
                bus.reject(self.inbox.key, ValueError(f"finger {finger} is not served here"))
            elif t == tick:
                if slot[i] is None:
                    slot[i] = msg
                    missing -= 1
                else:
                    bus.reject(self.inbox.key, ValueError(f"duplicate tick {t} finger {finger}"))
            elif tick < t <= tick + self.horizon:
                later = self.pending.setdefault(t, [None] * self.n)
                if later[i] is None:
                    later[i] = msg
                else:
                    bus.reject(self.inbox.key, ValueError(f"duplicate tick {t} finger {finger}"))
            elif t > tick or self.count_stale:
                bus.reject(self.inbox.key, ValueError(f"tick {t} out of order (expected {tick})"))
        self.inbox.waiting_for = None
        return slot
