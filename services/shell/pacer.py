"""Realtime pacing: a loop at a fixed period on the monotonic clock (sleep, then spin).

``Pacer.wait()`` sleeps until shortly before the next deadline and spins the rest, so the
wake-up jitter is the spin's, not the scheduler's; with no spin it sleeps to the deadline
(on fewer cores than busy loops a spin only takes the CPU another loop needs: docs/design.md
§3.3). A loop that overran its deadline skips ahead instead of bursting to catch up (each
loop uses the newest input it has); :class:`LoopStats` counts a period over 1.5 nominal as a
deadline miss. Optional SCHED_FIFO priority and CPU affinity, with one log line and a quiet
fallback when the process is not allowed.
"""

from __future__ import annotations

import os
import time

from services.shell.health import LoopStats
from services.shell.log import ServiceLog

SPIN_S = 150e-6
#: The stack's loops at 1 kHz (physics and two boards) plus the coordinator's.
BUSY_LOOPS = 4


def spin_s(setting: str, cpus: int | None = None) -> float:
    """The spin of a ``spin_us`` setting, s: ``auto`` spins only with more cores than busy
    loops (``cpus``: default, the CPUs this process may run on)."""
    if setting != "auto":
        return float(setting) * 1e-6
    return SPIN_S if (cpus or len(os.sched_getaffinity(0))) > BUSY_LOOPS else 0.0


class Pacer:
    def __init__(self, period_s: float, stats: LoopStats, spin_s: float = SPIN_S) -> None:
        self.period_s = period_s
        self.stats = stats
        self.spin_s = min(spin_s, period_s / 4)
        self.next_s = time.monotonic() + period_s

    def wait(self) -> float:
        """Block until the next deadline; returns the monotonic time it woke (s)."""
        target = self.next_s
        now = time.monotonic()
        if now > target:  # this iteration overran its deadline: skip ahead
            self.next_s = now + self.period_s
            self.stats.mark(now)
            return now
        if target - now > self.spin_s:
            time.sleep(target - now - self.spin_s)
        while (now := time.monotonic()) < target:
            pass
        self.next_s = target + self.period_s
        self.stats.mark(now)
        return now


class ScheduledClock:
    """A loop's own clock: monotonic time less the gaps in which the loop did not run.

    Each ``advance(now_s)`` (one per loop iteration) adds the time since the last one, but
    at most ``max_gap_s``: a longer gap means this process was not scheduled (the machine
    stalled, or the process was stopped), and that time did not pass for the loop. Timeouts
    on it (foc's command watchdog, the coordinator's stale readings, physics' torque hold)
    then measure how long a peer was silent while this loop was running to hear it, so a
    stall of the whole machine trips nothing, while a peer that is really gone still trips
    them on time (docs/design.md §8)."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self.now_s = 0.0
        self._last: float | None = None

    def advance(self, monotonic_s: float) -> float:
        """The clock at this iteration, s."""
        if self._last is not None:
            self.now_s += min(monotonic_s - self._last, self.max_gap_s)
        self._last = monotonic_s
        return self.now_s


def apply_realtime_policy(log: ServiceLog, priority: int, cpus: str) -> None:
    """SCHED_FIFO at ``priority`` (0: leave the scheduler alone) and CPU affinity."""
    if cpus:
        try:
            os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
            log.info("cpu affinity set", cpus=cpus)
        except (OSError, ValueError) as e:
            log.info("cpu affinity not applied", cpus=cpus, reason=str(e))
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            log.info("SCHED_FIFO priority set", priority=priority)
        except (OSError, PermissionError) as e:
            log.info("SCHED_FIFO not permitted, normal priority", reason=str(e))
