"""The two drivers that run any :class:`~qddhand.services.shell.node.Node` (docs/design.md §3.4).

:class:`Driver` declares the node's input subscriptions and its health publisher; ``run()``
drives the node under the service's clock and returns the loop's timing summary:

- lockstep: for each of the node's ticks, collect exactly the messages the tick needs
  (:class:`~qddhand.services.shell.lockstep.TickCollector`: every wait has a timeout, a vanished
  sender is named), step, mark. The timing splits a tick's wall time into waiting,
  stepping and publishing, and gives the loop thread's own CPU per step (logged by every
  node as ``loop done``).
- realtime: paced by the monotonic clock (:class:`~qddhand.services.shell.pacer.Pacer`), stamped
  on the stamp clock (``bus.stamps``: services.shell.stamps); each period drains every
  input, refuses stale, future, other-clock and foreign-finger messages
  (:func:`~qddhand.services.shell.health.admit_input`), keeps the newest message per finger, and
  steps. The session ends after ``node.steps`` steps, when ``node.ends_with`` has gone, or
  on a stop signal (through one last step where the node asks for it).
"""

from __future__ import annotations

import math
import time

from qddhand.services.shell.bus import Bus, Inbox
from qddhand.services.shell.health import HealthReporter, InputStats, LoopStats, admit_input
from qddhand.services.shell.lockstep import TickCollector
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Input, Node, Tick
from qddhand.services.shell.pacer import Pacer, ScheduledClock, apply_realtime_policy, spin_s
from qddhand.services.shell.topology import service_graph

#: Realtime: a gap between two iterations longer than this many periods (and 5 ms) is time
#: the loop was not scheduled, not time its peers were silent (:class:`ScheduledClock`).
MAX_GAP_PERIODS = 5
#: Realtime: how long a node waits, after ``ends_with`` has gone, for ``linger_for`` to go.
LINGER_S = 1.0


class Driver:
    """Runs ``node`` for ``n_ticks`` physics ticks of ``dt_s`` under ``bus.cfg.clock``."""

    def __init__(self, bus: Bus, log: ServiceLog, node: Node, dt_s: float, n_ticks: int) -> None:
        self.bus, self.log, self.node = bus, log, node
        self.realtime = bus.cfg.clock == "realtime"
        self.dt_ns = round(dt_s * 1e9)
        self.n_ticks = n_ticks
        self.period_s = dt_s * node.period_ticks
        self.boxes: dict[str, Inbox] = {
            i.name: bus.inbox(i.key, i.msg_type, i.sources.values(), i.capacity, decode=i.decode)
            for i in node.inputs
        }
        self.stats = LoopStats(period_s=self.period_s if self.realtime else None)
        self.inputs = InputStats(clock=bus.stamps.name)
        self.health = HealthReporter(bus, self.stats, inputs=self.inputs)
        self.latest = {i.name: [None] * len(i.fingers) for i in node.inputs}
        self.received_s = {i.name: [-math.inf] * len(i.fingers) for i in node.inputs}
        self._index = {i.name: {f: n for n, f in enumerate(i.fingers)} for i in node.inputs}
        self._ended_s: float | None = None  # realtime: when ends_with was seen gone

    def run(self) -> dict[str, str]:
        """Drive the node to the end of the session; the loop's timing figures."""
        cfg = self.bus.cfg  # realtime: deadlines; lockstep: a woken loop waits for no one
        apply_realtime_policy(self.log, cfg.rt_priority, cfg.cpus)
        summary = self._realtime() if self.realtime else self._lockstep()
        self.log.info("loop done", **summary)
        t_ns, now_s = self._end
        self.node.finish(self._tick(self.n_ticks, t_ns, {}, now_s=now_s))
        self.health.poll(self.n_ticks, self.n_ticks * self.dt_ns, state="done", force=True)
        return summary

    # -- shared -------------------------------------------------------------------------
    def _tick(self, k: int, t_ns: int, fresh: dict[str, list], **kw) -> Tick:
        """Lockstep defaults: the next tick's control time, the clock now."""
        kw.setdefault("t_next_ns", t_ns + self.node.period_ticks * self.dt_ns)
        kw.setdefault("now_s", time.monotonic())
        return Tick(
            k=k,
            t_ns=t_ns,
            fresh=fresh,
            latest=self.latest,
            received_s=self.received_s,
            **kw,
        )

    def _publish_s(self) -> float:
        """Wall time the node's publishers spent publishing so far, s (health excluded)."""
        return sum(p.busy_s for p in self.bus.publishers if p is not self.health.pub)

    # -- lockstep -----------------------------------------------------------------------
    def _lockstep(self) -> dict[str, str]:
        node, cfg = self.node, self.bus.cfg
        first = cfg.startup_timeout_s + cfg.timeout_s  # physics' start barrier comes first
        collectors = {
            i.name: TickCollector(
                self.boxes[i.name],
                i.fingers,
                count_stale=not i.sampled,
                source_of=i.sources or None,
                first_timeout_s=first if i.after_barrier else None,
                finger_of=i.finger_of,
            )
            for i in node.inputs
        }
        # Its first tick's messages must reach every reader: the recording (the digest's
        # terms) and the lockstep nodes that read them. Physics' barrier saw their tokens,
        # but this session may not have their subscriptions yet (a board's tick-0 reading
        # lost to the coordinator: every loop waiting 10 s, docs/design.md §9); a token
        # comes after its subscription on the same link, so seeing it here is enough.
        n = next((i.n_fingers for i in node.inputs if i.n_fingers), None)  # the hand's
        graph = service_graph(cfg.graph, (), n)
        readers = [*(graph.recorders if cfg.record else ()), *graph.readers(self.bus.name)]
        if readers:
            self.bus.wait_alive(list(dict.fromkeys(readers)), cfg.startup_timeout_s, watch=False)
        node.start(self._tick(0, 0, {}))
        wait_s = step_s = 0.0
        publish0 = self._publish_s()
        steps = 0
        cpu0 = time.thread_time()
        for k in range(0, self.n_ticks, node.period_ticks):
            t0 = time.perf_counter()
            fresh: dict[str, list] = {}
            for i in node.inputs:
                needed = i.tick_needed(k)
                if needed is not None:
                    fresh[i.name] = self.latest[i.name] = collectors[i.name].collect(needed)
            t1 = time.perf_counter()
            now_s = time.monotonic()
            for i in node.inputs:
                if i.name in fresh:
                    self.received_s[i.name] = [now_s] * len(i.fingers)
            t_ns = k * self.dt_ns
            node.step(self._tick(k, t_ns, fresh, now_s=now_s))
            step_s += time.perf_counter() - t1
            wait_s += t1 - t0
            steps += 1
            self.stats.mark(time.monotonic())
            self.health.poll(k, t_ns)
        self._end = (self.n_ticks * self.dt_ns, time.monotonic())
        n = max(steps, 1)
        publish_s = self._publish_s() - publish0
        return {
            "loop_thread_cpu_us_per_step": f"{(time.thread_time() - cpu0) / n * 1e6:.0f}",
            "wait_us_per_tick": f"{wait_s / n * 1e6:.0f}",
            "step_us_per_tick": f"{(step_s - publish_s) / n * 1e6:.0f}",
            "publish_us_per_tick": f"{publish_s / n * 1e6:.0f}",
        }

    # -- realtime -----------------------------------------------------------------------
    def _ending(self) -> str:
        """Why the session ends now ('' while it runs); a stop signal raises
        :class:`Stopping` unless the node ends the session itself."""
        bus, node = self.bus, self.node
        if bus.stop.is_set():
            if not node.stop_ends_session:
                bus.check_stop([])
            return bus.stop_reason or "stop requested"
        if node.ends_with and bus.ended_by(node.ends_with):
            now = time.monotonic()
            self._ended_s = self._ended_s or now
            waiting = node.linger_for and not bus.ended_by(node.linger_for)
            if waiting and now - self._ended_s < LINGER_S * node.linger_factor:
                return ""
            return f"{node.ends_with} ended the session"
        return ""

    def _admit(self, i: Input, msgs: list, now_s: float, now_ns: int) -> list:
        """The realtime freshness rule on one input's drained messages; the admitted ones."""
        bus, key = self.bus, self.boxes[i.name].key
        index, latest, received = self._index[i.name], self.latest[i.name], self.received_s[i.name]
        fresh = []
        for msg in msgs:
            finger = i.finger_of(msg)
            n = index.get(finger)
            if n is None:
                bus.reject(key, ValueError(f"finger {finger} is not served here"))
            elif admit_input(bus, self.inputs, key, msg, now_ns, finger=finger):
                fresh.append(msg)
                latest[n], received[n] = msg, now_s
                continue
            if i.on_refuse is not None:
                i.on_refuse()
        return fresh

    def _realtime(self) -> dict[str, str]:
        node, bus, cfg = self.node, self.bus, self.bus.cfg
        pacer = Pacer(self.period_s, self.stats, spin_s(cfg.spin_us))
        clock = ScheduledClock(max(MAX_GAP_PERIODS * self.period_s, 0.005))
        now_ns = bus.stamps.now_ns()
        node.start(self._tick(0, now_ns, {}, t_next_ns=now_ns, now_s=0.0))
        used = self.inputs.used
        step = 0
        while node.steps is None or step < node.steps:
            now = clock.advance(pacer.wait())
            ending = self._ending()
            drained = {i.name: self.boxes[i.name].drain() for i in node.inputs}
            now_ns = bus.stamps.now_ns()  # after the drains: nothing drained is newer than it
            fresh = {i.name: self._admit(i, drained[i.name], now, now_ns) for i in node.inputs}
            k = step * node.period_ticks
            tick = self._tick(
                k,
                now_ns,
                fresh,
                t_next_ns=now_ns,
                now_s=now,
                lost=frozenset(bus.lost),
                ending=ending,
                used=lambda t_ns, now_ns=now_ns: used(t_ns, now_ns),
            )
            state = node.step(tick)
            self.health.poll(k, now_ns, state=state)
            if ending:
                self.log.info("session over", reason=ending)
                break
            step += 1
        self._end = (bus.stamps.now_ns(), clock.now_s)
        p50, p99, pmax = self.stats.percentiles_us()
        return {
            "period_p50_us": f"{p50:.0f}",
            "period_p99_us": f"{p99:.0f}",
            "period_max_us": f"{pmax:.0f}",
            "deadline_misses": str(self.stats.misses),
        }
