"""Loop timing and input statistics (pure) and the periodic health message."""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Mapping

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.shell.stamps import off_clock

#: Realtime senders stamp t_ns on the stamp clock, the receiver's too (services.shell.stamps;
#: the coordinator's staleness check relies on it too); this much slack, no more, for a
#: message stamped after the receiver read its clock. It also bounds how long a forged
#: future stamp can shadow a stream (later real messages are not newer than it).
FUTURE_S = 0.01


def process_cpu_s() -> float:
    """This process's CPU time so far (user + system, every thread: Zenoh's too), s."""
    t = os.times()
    return t.user + t.system


def percentiles_us(values_s) -> tuple[float, float, float]:
    """(p50, p99, max) of durations in s, as µs; zeros for none."""
    if not values_s:
        return (0.0, 0.0, 0.0)
    s = sorted(values_s)
    n = len(s)
    return (s[n // 2] * 1e6, s[min(n - 1, int(n * 0.99))] * 1e6, s[-1] * 1e6)


#: A period longer than this many nominal periods is a deadline miss: the one definition,
#: in the loops' health (so in ``qddhand run``'s and ``info``'s reports) and in the benches.
MISS_FACTOR = 1.5


class LoopStats:
    """Period statistics over a sliding window; time is an input (s). With ``period_s``
    (a deadline loop's nominal period, s) a period over :data:`MISS_FACTOR` of it, start to
    start of two iterations, counts as a deadline miss."""

    def __init__(self, window: int = 2000, period_s: float | None = None) -> None:
        self.periods: deque[float] = deque(maxlen=window)
        self.deadline_s = None if period_s is None else MISS_FACTOR * period_s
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
        return percentiles_us(self.periods)


class InputStats:
    """A realtime loop's inputs (time is an input, ns on the stamp clock named ``clock``).

    ``admit`` is the freshness rule per stream: a message must be on the receiver's stamp
    clock (:func:`~qddhand.services.shell.stamps.off_clock`), newer than the newest one
    accepted on its stream (older: stale or replayed; equal: a duplicate) and at most
    ``future_s`` ahead of now; refusals are counted in ``refused``. ``used`` records the age
    of an input when the loop uses it (sliding window, like :class:`LoopStats`' periods).
    """

    def __init__(
        self, window: int = 2000, future_s: float = FUTURE_S, clock: str = "monotonic"
    ) -> None:
        self.ages: deque[float] = deque(maxlen=window)
        self.clock = clock
        self.future_ns = round(future_s * 1e9)
        self.newest: dict[object, int] = {}
        self.refused = 0

    def admit(self, stream: object, t_ns: int, now_ns: int) -> str:
        """'' if the message is accepted (it becomes the stream's newest), else why not."""
        newest = self.newest.get(stream)
        why = off_clock(t_ns, now_ns, self.clock)
        if not why and newest is not None and t_ns <= newest:
            why = f"t_ns {t_ns} not newer than the stream's newest {newest} (stale or replayed)"
        if not why and t_ns > now_ns + self.future_ns:
            why = f"t_ns {t_ns} is {(t_ns - now_ns) * 1e-9:.3g} s in the future"
        if not why:
            self.newest[stream] = t_ns
            return ""
        self.refused += 1
        return why

    def used(self, t_ns: int, now_ns: int) -> None:
        """The loop uses an input stamped ``t_ns`` at ``now_ns``."""
        self.ages.append((now_ns - t_ns) * 1e-9)

    def percentiles_us(self) -> tuple[float, float, float]:
        """(p50, p99, max) input age over the window, µs; zeros before any use."""
        return percentiles_us(self.ages)


def admit_input(bus, inputs: InputStats, key: str, msg, now_ns: int, *, finger: int) -> bool:
    """The freshness rule on a realtime input received on ``key`` for ``finger`` (one
    stream per finger); a refusal is also counted (and logged) as rejected on the bus."""
    why = inputs.admit((key, finger), msg.t_ns, now_ns)
    if why:
        bus.reject(key, ValueError(why))
    return not why


class HealthReporter:
    """Publishes a Health message every ``1/health_hz`` wall seconds when polled."""

    def __init__(
        self,
        bus,
        stats: LoopStats,
        extra_counts: Callable[[], Mapping[str, int]] | None = None,
        inputs: InputStats | None = None,
        own: Callable[[str, bytes], None] | None = None,
    ) -> None:
        """``extra_counts`` adds service-specific totals to ``sent`` (e.g. ``recorded``);
        ``inputs`` gives the input ages and stale refusals (zeros without). ``own`` (the
        recorder, subscribed to its own health): each health message goes to it, key and
        payload, instead of to this session's own subscribers."""
        self.bus = bus
        self.extra_counts = extra_counts
        self.own = own
        self.stats = stats
        self.inputs = inputs or InputStats(window=1)
        key = keys.health(bus.cfg.hand_id, bus.name)
        self.pub = bus.publisher(key, remote_only=own is not None)
        # the last one waits for room (the loop is over): its counts are the session's
        # totals, which the recorder checks what it received against (recorder.losses)
        self.last = bus.publisher(key, remote_only=own is not None, block=True)
        self.realtime = bus.cfg.clock == "realtime"
        self.period_s = 1.0 / bus.cfg.health_hz
        self.next_s = 0.0
        self.last_count = 0
        self.last_s = time.monotonic()
        self.last_cpu_s = process_cpu_s()
        self.queue_drops = 0

    def poll(self, tick: int, t_ns: int, state: str = "running", force: bool = False) -> None:
        """Publish if due (or ``force``). ``t_ns``: the loop's control time in lockstep; in
        realtime a health message is stamped on the stamp clock when it is published, like
        every realtime message (recorder.timebase)."""
        now = time.monotonic()
        if now < self.next_s and not force:
            return
        self.next_s = now + self.period_s
        elapsed = max(now - self.last_s, 1e-9)
        rate = (self.stats.count - self.last_count) / elapsed
        cpu_s = process_cpu_s()
        cpu_pct = (cpu_s - self.last_cpu_s) / elapsed * 100.0
        self.last_count, self.last_s, self.last_cpu_s = self.stats.count, now, cpu_s
        p50, p99, pmax = self.stats.percentiles_us()
        a50, a99, amax = self.inputs.percentiles_us()
        prefix = len(keys.hand(self.bus.cfg.hand_id)) + 1
        mine = (self.pub, self.last)
        sent = {p.key[prefix:]: p.count for p in self.bus.publishers if p not in mine}
        if self.extra_counts is not None:
            sent.update(self.extra_counts())
        payload = m.Health(
            tick=tick,
            t_ns=self.bus.stamps.now_ns() if self.realtime else t_ns,
            service=self.bus.name,
            state=state,
            loop_hz=rate,
            period_p50_us=p50,
            period_p99_us=p99,
            period_max_us=pmax,
            deadline_misses=self.stats.misses,
            rejected=self.bus.rejected,
            queue_drops=self.queue_drops,
            input_age_p50_us=a50,
            input_age_p99_us=a99,
            input_age_max_us=amax,
            rejected_stale=self.inputs.refused,
            sent=sent,
            wall_ns=time.time_ns(),
            cpu_s=cpu_s,
            cpu_pct=cpu_pct,
        ).encode()
        (self.last if state == "done" else self.pub).put_raw(payload)
        if self.own is not None:
            self.own(self.pub.key, payload)
