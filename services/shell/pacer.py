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

import contextlib
import ctypes
import errno
import os
import threading
import time

from qddhand.services.shell.health import LoopStats
from qddhand.services.shell.log import ServiceLog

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


def process_threads() -> list[int]:
    """The native ids of this process's threads (Linux ``/proc/self/task``)."""
    return sorted(int(t) for t in os.listdir("/proc/self/task"))


#: SCHED_FIFO priority of realtime loops unless told otherwise (ros2_control's controller
#: manager's default; docs/design.md §9).
DEFAULT_RT_PRIORITY = 50


def auto_rt_priority(clock: str, cpus: int | None = None) -> int:
    """``rt_priority`` ``auto``: :data:`DEFAULT_RT_PRIORITY` in realtime on a machine with
    more cores than the stack's busy loops (``cpus``: default, the CPUs this process may run
    on), else 0. With fewer, FIFO loops leave the routers, the recorder and every
    normal-priority thread only what they do not use, and on 2 cores 7 of the 39 serial
    tests fail so (a service's liveliness lost, boards' watchdogs, a node's schema
    unanswered: docs/design.md §9); ``--rt-priority 50`` asks for it there."""
    if clock != "realtime":
        return 0
    return DEFAULT_RT_PRIORITY if (cpus or len(os.sched_getaffinity(0))) > BUSY_LOOPS else 0


_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


def fifo_permitted(priority: int) -> str:
    """'' if this process may run a thread under SCHED_FIFO at ``priority``, else why not
    (tried on a short-lived thread, so no thread of the caller changes scheduling)."""
    why: list[str] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as e:
            why.append(e.strerror or str(e))

    t = threading.Thread(target=probe, name="fifo-probe")
    t.start()
    t.join()
    return why[0] if why else ""


def lock_memory() -> str:
    """``mlockall`` of the process's current and future pages, each locked when first
    touched (``MCL_ONFAULT``: a thread's stack is not faulted in whole): no page fault on
    swap-in in a loop. '' when locked, else why not (RLIMIT_MEMLOCK without CAP_IPC_LOCK)."""
    libc = ctypes.CDLL(None, use_errno=True)
    for flags in (_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT, _MCL_CURRENT | _MCL_FUTURE):
        if libc.mlockall(flags) == 0:
            return ""
        err = ctypes.get_errno()
        if err != errno.EINVAL:  # EINVAL: a kernel without MCL_ONFAULT (before 4.4)
            break
    return os.strerror(err)


def apply_realtime_policy(log: ServiceLog, priority: int, cpus: str) -> None:
    """CPU affinity for every thread of the process, and SCHED_FIFO with locked memory
    (``priority`` 0: leave the scheduler and memory alone): the calling loop thread at
    ``priority``, every other thread at ``priority - 1`` (docs/design.md §9).

    The others are Zenoh's runtime threads, which deliver and send the loop's messages, and
    the alarm thread, which shares the loop's GIL. One step below the loop they never preempt
    it, and normal work (the recorder, tools) never preempts them: on this 2-core VM the 1 kHz
    loops missed 0.03-0.11 % of their deadlines so, against 0.06-0.51 % with only the loop
    thread FIFO (bench/realtime_jitter). Threads started later inherit their creator's
    policy. Without permission, one log line each and normal scheduling."""
    me = threading.get_native_id()
    others = [t for t in process_threads() if t != me]
    if cpus:
        try:
            mask = {int(c) for c in cpus.split(",")}
            os.sched_setaffinity(me, mask)
            for tid in others:
                with contextlib.suppress(ProcessLookupError):  # a thread that has ended
                    os.sched_setaffinity(tid, mask)
            log.info("cpu affinity set", cpus=cpus, threads=1 + len(others))
        except (OSError, ValueError) as e:
            log.info("cpu affinity not applied", cpus=cpus, reason=str(e))
    if priority > 0:
        helper = os.sched_param(max(priority - 1, 1))
        try:
            os.sched_setscheduler(me, os.SCHED_FIFO, os.sched_param(priority))
            for tid in others:
                with contextlib.suppress(ProcessLookupError):  # a thread that has ended
                    os.sched_setscheduler(tid, os.SCHED_FIFO, helper)
            log.info("SCHED_FIFO priority set", priority=priority, threads=1 + len(others))
        except OSError as e:
            log.info("SCHED_FIFO not permitted, normal priority", reason=str(e))
            return
        if why := lock_memory():
            log.info("memory not locked", reason=why)
        else:
            log.info("memory locked")
