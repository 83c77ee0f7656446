"""A recording's one time base (docs/design.md §6): how a message's ``t_ns`` becomes its MCAP
log time, and which stamps a session admits.

- lockstep: log time = control time ``t_ns`` from 0; the session's origin is 0.
- realtime: senders stamp ``t_ns`` on the stamp clock (services.shell.stamps; the
  services' freshness rules compare it with their own). On ``monotonic`` stamps the recorder
  adds one offset, wall minus monotonic read once at the session's start; ``realtime``
  stamps are wall time already (offset 0). Log time is thus wall-clock epoch ns (as rosbag2
  and Foxglove expect) and every message keeps its sender's stamp. The origin is the
  recorder's start. The ``time_base`` record names the stamp clock.

A stamp outside the session would stretch its timeline: a realtime message stamped more than
``FUTURE_S`` ahead of the recorder's stamp clock (as the services refuse; one on another
clock altogether with the services' hint) or before the session began, a lockstep one past
the scenario's end.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from qddhand.services.shell.health import FUTURE_S
from qddhand.services.shell.stamps import StampClock, off_clock

#: Realtime: how long before the recorder's start a received message may be stamped (a
#: sender's queue at start-up); anything older is not of this session.
PAST_S = 1.0
#: Lockstep: the last stamps of a session are its ``done`` health at ``duration_s``.
END_SLACK_S = 1.0
#: The default stamp clock (services.shell.config's ``stamp_clock``).
MONOTONIC = StampClock("monotonic")


@dataclasses.dataclass(frozen=True)
class TimeBase:
    """``origin_ns`` and ``limit_ns`` in ``t_ns`` units; ``to_log_ns`` is added to get log time."""

    clock: str
    origin_ns: int
    to_log_ns: int
    limit_ns: int | None = None  # lockstep: the largest admitted t_ns
    stamps: StampClock | None = None  # realtime: the clock t_ns is on

    @staticmethod
    def lockstep(duration_s: float) -> TimeBase:
        return TimeBase("lockstep", 0, 0, round((duration_s + END_SLACK_S) * 1e9))

    @staticmethod
    def realtime(
        monotonic_ns: int | None = None,
        wall_ns: int | None = None,
        stamps: StampClock = MONOTONIC,
    ) -> TimeBase:
        """Now (or the given clock readings) as the session's start, stamps on ``stamps``."""
        wall = time.time_ns() if wall_ns is None else wall_ns
        if stamps.name == "realtime":  # the stamps are wall time
            return TimeBase("realtime", wall, 0, stamps=stamps)
        mono = stamps.now_ns() if monotonic_ns is None else monotonic_ns
        return TimeBase("realtime", mono, wall - mono, stamps=stamps)

    def now_ns(self) -> int:
        """The recorder's stamp clock now (0 in lockstep: the limit is control time)."""
        return self.stamps.now_ns() if self.stamps else 0

    def log_ns(self, t_ns: int) -> int:
        return t_ns + self.to_log_ns

    def admit(self, t_ns: int, now_ns: int) -> str:
        """'' if a message stamped ``t_ns`` belongs on this session's timeline, else why not.
        ``now_ns``: realtime, the recorder's stamp clock (unused in lockstep)."""
        if self.limit_ns is not None:
            if t_ns > self.limit_ns:
                return f"t_ns {t_ns} is past the session's end ({self.limit_ns} ns)"
            return ""
        if t_ns > now_ns + round(FUTURE_S * 1e9):
            why = f"t_ns {t_ns} is {(t_ns - now_ns) * 1e-9:.3g} s in the future"
        elif t_ns < self.origin_ns - round(PAST_S * 1e9):
            why = f"t_ns {t_ns} is {(self.origin_ns - t_ns) * 1e-9:.3g} s before the session"
        else:
            return ""
        hint = off_clock(t_ns, now_ns, self.stamps.name)
        return f"{why}; {hint}" if hint else why

    def to_dict(self) -> dict[str, Any]:
        """The ``time_base`` entry of the ``session`` record."""
        return {
            "clock": self.clock,
            "log_time": "wall_epoch_ns" if self.clock == "realtime" else "control_ns",
            **({"stamp_clock": self.stamps.name} if self.stamps else {}),
            "origin_log_ns": self.log_ns(self.origin_ns),
            "t_ns_to_log_ns": self.to_log_ns,
        }
