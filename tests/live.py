"""A running realtime stack as a test sees it through its own Zenoh session (``Live``), and
what an operator does to it: restart the task, wait for a held ball, stop the run."""

from __future__ import annotations

import signal
import time

from helpers import holds_ball, wait_for

from qddhand.proto import keys
from qddhand.proto import messages as m

RETRY_S = 4.0  # an operator retries a grasp not held after this long
TRIPS = (m.EventKind.FAULT, m.EventKind.WATCHDOG)


def first_event(
    events, source: str, kind: m.EventKind, finger: int | None = None, after_ns: int = 0
):
    """The first event of ``source`` and ``kind`` (of ``finger``, if given) stamped after
    ``after_ns``; None if there is none."""
    return next(
        (
            e
            for e in events
            if e.source == source
            and e.kind == kind
            and finger in (None, e.finger)
            and e.t_ns > after_ns
        ),
        None,
    )


class Live:
    """The newest ground truth and finger 0's newest reading (raw, decoded on demand: they
    come at 1 kHz), every event and the newest health of each service, with the wall time
    its first health came."""

    def __init__(self, session, hand_id: str) -> None:
        self.truth: bytes | None = None
        self.reading: bytes | None = None
        self.events: list[m.Event] = []
        self.health: dict[str, m.Health] = {}
        self.first_health_wall_ns: dict[str, int] = {}
        session.declare_subscriber(keys.truth(hand_id), self._truth)
        session.declare_subscriber(keys.encoder(hand_id, 0), self._reading)
        session.declare_subscriber(f"{keys.hand(hand_id)}/event/*", self._event)
        session.declare_subscriber(keys.health_all(hand_id), self._health)

    def _truth(self, s) -> None:
        self.truth = s.payload.to_bytes()

    def _reading(self, s) -> None:
        self.reading = s.payload.to_bytes()

    def _event(self, s) -> None:
        self.events.append(m.Event.decode(s.payload.to_bytes()))

    def _health(self, s) -> None:
        h = m.Health.decode(s.payload.to_bytes())
        self.health[h.service] = h
        self.first_health_wall_ns.setdefault(h.service, time.time_ns())

    def grasped(self) -> bool:
        return self.truth is not None and holds_ball(m.GroundTruth.decode(self.truth))

    def truth_t_ns(self) -> int:
        return m.GroundTruth.decode(self.truth).t_ns if self.truth is not None else 0

    def applied_nm(self) -> float:
        """The largest torque finger 0's board applies now."""
        if self.reading is None:
            return 0.0
        return max(map(abs, m.EncoderReading.decode(self.reading).applied_torque_nm))

    def wait_truth_s(self, dt_s: float, what: str) -> None:
        """Until physics has run ``dt_s`` further (its own clock: stalls don't count)."""
        later = self.truth_t_ns() + round(dt_s * 1e9)
        wait_for(lambda: self.truth_t_ns() > later, 10 + 2 * dt_s, what)

    def event(self, source: str, kind: m.EventKind, finger: int | None = None, after_ns: int = 0):
        """The first such event stamped after ``after_ns`` (None yet)."""
        return first_event(self.events, source, kind, finger, after_ns)

    def trips(self, after_ns: int) -> list[m.Event]:
        """The faults and watchdog trips stamped after ``after_ns``."""
        return [e for e in self.events if e.kind in TRIPS and e.t_ns > after_ns]


def set_task(session, hand_id: str) -> None:
    """The operator restarts the scenario's own task (re-arming the boards' watchdogs)."""
    req = m.ControlRequest(tick=0, t_ns=0, op="set_task", task="", finger=-1, params={})
    reply = [
        m.ControlReply.decode(r.ok.payload.to_bytes())
        for r in session.get(keys.control(hand_id), payload=req.encode(), timeout=5)
    ]
    assert reply and reply[0].accepted, reply


def hold_the_ball(
    live: Live,
    session,
    hand_id: str,
    *,
    since_ns: int = 0,
    timeout_s: float = 30,
    steady_s: float = 0.3,
) -> int:
    """Until the hand has held the ball for ``steady_s`` of physics time (every sample seen,
    one per 50 ms, grasped: the grasp has settled). A trip after ``since_ns`` and before
    that (this loaded 2-core VM stalls a loop past the bounds now and then), or no grasp
    within RETRY_S, is answered as an operator would: set_task again. Returns how many trips
    it answered."""
    deadline = time.monotonic() + timeout_s
    answered, held_from, retry_at = 0, None, time.monotonic() + RETRY_S
    while True:
        if live.grasped():
            t = live.truth_t_ns()
            held_from = t if held_from is None else held_from
            if t - held_from >= steady_s * 1e9:
                return answered
        else:
            held_from = None
        trips = live.trips(since_ns)
        if len(trips) > answered or time.monotonic() > retry_at:
            # a trip, or a grasp that failed (a stalled loop closed one finger late and the
            # ball was knocked onto the tips): the operator starts the task again
            answered, held_from = len(trips), None
            retry_at = time.monotonic() + RETRY_S
            set_task(session, hand_id)
        assert time.monotonic() < deadline, f"the ball not held in {timeout_s} s: {trips}"
        time.sleep(0.05)


def stop_run(p) -> str:
    """SIGINT the launcher: it stops every service (the recorder finishes its file)."""
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=20)
    return out
