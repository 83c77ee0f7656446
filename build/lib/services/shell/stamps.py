"""The stamp clock of realtime messages (docs/design.md §3.3): the one clock every realtime
``t_ns`` is read on, by its sender, and every comparison with a stamp (freshness, input
ages, the recorder's time base) reads too. Pacing, timeouts and durations stay on the
monotonic clock of the process; lockstep stamps are control time and use no clock.

- ``monotonic`` (the default): CLOCK_MONOTONIC, never stepped, but one computer's own:
  every service of a hand on one computer (or in network namespaces of one kernel).
- ``realtime``: CLOCK_REALTIME, shared by computers whose clocks are synchronised (PTP with
  ``ptp4l`` and ``phc2sys``, or chrony: docs/deployment.md). Not CLOCK_TAI: the kernel's
  TAI is REALTIME plus an offset that is 0 unless ``phc2sys``/chrony set it, so it adds
  nothing the services need (one offset on every host leaves every difference as it is).

A stamp more than :data:`OTHER_CLOCK_S` away from the receiver's stamp clock cannot be on
it: :func:`off_clock` says so, with what the operator should do (the services refuse it;
the bus logs the first such refusal at once, then at most every ``CLOCK_LOG_S``).
"""

from __future__ import annotations

import dataclasses
import time

STAMP_CLOCKS = {"monotonic": time.CLOCK_MONOTONIC, "realtime": time.CLOCK_REALTIME}
#: Farther from the receiver's stamp clock than any start-up backlog (a start barrier waits
#: 30 s at most), nearer than two computers' monotonic clocks usually are (each counts from
#: its own boot; closer ones still fail the freshness rule, without this hint).
OTHER_CLOCK_S = 60.0
#: The text that marks a refusal of :func:`off_clock` (the bus logs those apart).
MARK = "this host's stamp clock"


@dataclasses.dataclass(frozen=True)
class StampClock:
    """One of :data:`STAMP_CLOCKS` by name; ``now_ns()`` reads it."""

    name: str = "monotonic"

    def __post_init__(self) -> None:
        if self.name not in STAMP_CLOCKS:
            raise ValueError(f"stamp clock must be one of {', '.join(STAMP_CLOCKS)}")

    def now_ns(self) -> int:
        return time.clock_gettime_ns(STAMP_CLOCKS[self.name])


def off_clock(t_ns: int, now_ns: int, clock: str) -> str:
    """'' when a stamp ``t_ns`` may be on the receiver's ``clock`` read ``now_ns``, else why
    not and what to do about it."""
    skew_s = (t_ns - now_ns) * 1e-9
    if abs(skew_s) <= OTHER_CLOCK_S:
        return ""
    side = "ahead of" if skew_s > 0 else "behind"
    if clock == "monotonic":
        advice = "services on several computers need --stamp-clock realtime on every one"
    else:
        advice = "synchronise the computers' clocks (PTP or chrony)"
    return f"stamps {abs(skew_s):.0f} s {side} {MARK} ({clock}): {advice} (docs/deployment.md)"


def is_off_clock(why: str) -> bool:
    """Whether a refusal's text is one of :func:`off_clock`'s."""
    return MARK in why
