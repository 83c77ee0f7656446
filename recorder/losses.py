"""No silent loss: each stream's received count against its senders' ``sent`` (pure).

Every service's health message carries ``sent``, the messages it has published per stream
(services.shell.health). A service puts its health after the messages it counts, on the same
links at the same priority, so when the recorder reads a health message it has received
every message that health counts, unless some were lost on the way (realtime publishers drop
on a congested link rather than wait: a stalled recorder, docs/design.md §9). A health
message lost too only defers the check: the counts are totals. The last one of a session
waits for room, so the session's totals always arrive. :class:`LossTracker` compares, per
key, the senders' totals with what reached the recorder (recorded or refused as malformed:
refused is not lost) and reports each loss once, as a :class:`Gap`: the messages lost from
the time the stream was last found whole until it is found whole again (or the session
ends), with that time range. The recorder files each gap as an event of kind ``gap``
(docs/design.md §6).

The recorder checks only the health of services it has seen alive (their liveliness
tokens): a replay republishes recorded health, whose counts are another session's.

``exact_start``: lockstep, where every loop waits for the recorder before its first message,
so the count is exact from the first message on. Realtime: a shortfall already there at the
first health that counts a stream is taken as sent before the recorder subscribed.
"""

from __future__ import annotations

import dataclasses

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError


@dataclasses.dataclass(frozen=True)
class Gap:
    """``lost`` messages of ``key`` that never reached the recorder, lost between session
    times ``from_s`` and ``to_s`` (s); ``sent`` and ``received``: the totals at ``to_s``."""

    key: str
    lost: int
    from_s: float
    to_s: float
    sent: int
    received: int

    def detail(self) -> str:
        """The event's text: stream (its key under the hand), count, time range."""
        stream = keys.split(self.key)[1]
        return (
            f"{stream}: {self.lost} messages lost between {self.from_s:.3f} and "
            f"{self.to_s:.3f} s ({self.received} of {self.sent} sent reached the recorder)"
        )


class LossTracker:
    """See the module docstring. ``hand_id``: the recorded hand; ``own``: the recorder's
    own service name (its health counts what it writes, not what it receives)."""

    def __init__(self, hand_id: str, own: str, exact_start: bool) -> None:
        self.prefix = keys.hand(hand_id) + "/"
        self.own = own
        self.exact_start = exact_start
        self.received: dict[str, int] = {}
        self._sent: dict[str, dict[str, int]] = {}  # key -> sender -> its settled count
        self._base: dict[str, int] = {}  # realtime: sent before the recorder subscribed
        self._reported: dict[str, int] = {}
        self._whole_s: dict[str, float] = {}  # when each key was last found whole
        self._open: dict[str, tuple[Gap, int, int]] = {}  # a loss still going on, per key

    def receive(self, key: str) -> None:
        """One sample of ``key`` reached the recorder."""
        self.received[key] = self.received.get(key, 0) + 1

    def health(self, h: m.Health, t_s: float) -> list[tuple[Gap, int, int]]:
        """Fold one health message, read at session time ``t_s`` (s); the gaps that ended
        (their streams found whole again), each with the tick and ``t_ns`` of the last
        health message that found it growing."""
        if h.service == self.own:
            return []
        gaps = []
        for suffix, n in sorted(h.sent.items()):
            key = self.prefix + suffix
            if not self._counted(key):
                continue
            by = self._sent.setdefault(key, {})
            by[h.service] = n
            sent, got = sum(by.values()), self.received.get(key, 0)
            if key not in self._whole_s:
                self._whole_s[key] = 0.0 if self.exact_start else t_s
                if not self.exact_start:
                    self._base[key] = max(sent - got, 0)
            short = sent - got - self._base.get(key, 0) - self._reported.get(key, 0)
            was = self._open.get(key)
            if short > 0:
                self._reported[key] = self._reported.get(key, 0) + short
                lost, since = (was[0].lost, was[0].from_s) if was else (0, self._whole_s[key])
                self._open[key] = (Gap(key, lost + short, since, t_s, sent, got), h.tick, h.t_ns)
            else:
                if was:
                    gaps.append(self._open.pop(key))
                self._whole_s[key] = t_s
        return gaps

    def finish(self) -> list[tuple[Gap, int, int]]:
        """At the session's end: every gap not yet ended."""
        out = list(self._open.values())
        self._open.clear()
        return out

    def _counted(self, key: str) -> bool:
        """Whether ``key`` is a stream (not a counter such as ``recorded``): a message type
        of the wire contract, or a user stream that reached the recorder."""
        if key in self.received:
            return True
        try:
            keys.message_type(key)
        except ProtoError:
            return False
        return True

    @property
    def lost(self) -> int:
        """Messages reported lost so far, every stream."""
        return sum(self._reported.values())


def gap_event(gap: Gap, source: str, tick: int, t_ns: int) -> m.Event:
    """The ``gap`` event the recorder files for ``gap``, at ``tick`` and ``t_ns``."""
    return m.Event(
        tick=tick, t_ns=t_ns, source=source, kind=m.EventKind.GAP, finger=-1, detail=gap.detail()
    )
