"""Loop timing statistics (pure) and the periodic health message."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Mapping

from proto import keys
from proto import messages as m


class LoopStats:
    """Period statistics over a sliding window, with deadline misses; time is an input (s)."""

    def __init__(self, window: int = 2000, deadline_s: float | None = None) -> None:
        self.periods: deque[float] = deque(maxlen=window)
        self.deadline_s = deadline_s
        self.last: float | None = None
        self.count = 0
        self.misses = 0

    def mark(self, now_s: float) -> None:
        """One loop iteration started at ``now_s``."""
        if self.last is not None:
            period = now_s - self.last
            self.periods.append(period)
            if self.deadline_s is not None and period > self.deadline_s:
                self.misses += 1
        self.last = now_s
        self.count += 1

    def percentiles_us(self) -> tuple[float, float, float]:
        """(p50, p99, max) of the window's periods, µs; zeros before two marks."""
        if not self.periods:
            return (0.0, 0.0, 0.0)
        s = sorted(self.periods)
        n = len(s)
        return (s[n // 2] * 1e6, s[min(n - 1, int(n * 0.99))] * 1e6, s[-1] * 1e6)


class HealthReporter:
    """Publishes a Health message every ``1/health_hz`` wall seconds when polled."""

    def __init__(
        self, bus, stats: LoopStats, extra_counts: Callable[[], Mapping[str, int]] | None = None
    ) -> None:
        """``extra_counts`` adds service-specific totals to ``sent`` (e.g. ``recorded``)."""
        self.bus = bus
        self.extra_counts = extra_counts
        self.stats = stats
        self.pub = bus.publisher(keys.health(bus.cfg.hand_id, bus.name))
        self.period_s = 1.0 / bus.cfg.health_hz
        self.next_s = 0.0
        self.last_count = 0
        self.last_s = time.monotonic()
        self.queue_drops = 0

    def poll(self, tick: int, t_ns: int, state: str = "running", force: bool = False) -> None:
        now = time.monotonic()
        if now < self.next_s and not force:
            return
        self.next_s = now + self.period_s
        rate = (self.stats.count - self.last_count) / max(now - self.last_s, 1e-9)
        self.last_count, self.last_s = self.stats.count, now
        p50, p99, pmax = self.stats.percentiles_us()
        prefix = len(keys.hand(self.bus.cfg.hand_id)) + 1
        sent = {p.key[prefix:]: p.count for p in self.bus.publishers if p is not self.pub}
        if self.extra_counts is not None:
            sent.update(self.extra_counts())
        self.pub.put(
            m.Health(
                tick=tick,
                t_ns=t_ns,
                service=self.bus.name,
                state=state,
                loop_hz=rate,
                period_p50_us=p50,
                period_p99_us=p99,
                period_max_us=pmax,
                deadline_misses=self.stats.misses,
                rejected=self.bus.rejected,
                queue_drops=self.queue_drops,
                sent=sent,
                wall_ns=time.time_ns(),
            )
        )
