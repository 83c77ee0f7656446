"""One node lifecycle (docs/design.md §3.4): what a service process declares and steps.

A node is the logic of one service: it declares its :class:`Input` streams, holds its
output publishers, and ``step(tick)`` turns one :class:`Tick` (time and inputs) into
outputs. It never waits, paces or decodes: a driver in :mod:`qddhand.services.shell.drivers` does,
the lockstep one by collecting exactly the messages a tick needs, the realtime one by
pacing on the monotonic clock and keeping the newest valid message per stream. (A node may
still serve queries on a port it holds: the coordinator's control queryable.) The same node
runs under either clock.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from qddhand.proto import keys
from qddhand.proto import messages as m


@dataclasses.dataclass(frozen=True)
class Input:
    """One subscribed stream, one message per finger and tick (``msg.finger``, ``msg.tick``).

    Lockstep: at tick k the node needs every finger's message of tick ``k - lag`` when
    ``k >= lag`` and ``(k - lag) % every == 0``. ``sampled``: the node reads only some of
    the stream's ticks (older ones are dropped silently, not counted as rejected).
    ``after_barrier``: the first message may take as long as physics' start barrier.
    ``hand_level``: one message per tick for the whole hand (no ``finger`` field), which
    fills the node's one finger slot (a foc's rotor state).
    ``n_fingers``: the node's hand's finger count, which a message with per-finger arrays
    (``msg_type.ROWS``) must have as rows (:meth:`decode`; None: any 1 to MAX_FINGERS).
    ``on_refuse`` is called for each realtime message refused (stale, future, wrong finger).
    """

    name: str
    key: str
    msg_type: type
    fingers: tuple[int, ...]
    sources: Mapping[int, str] = dataclasses.field(default_factory=dict)
    lag: int = 0
    every: int = 1
    sampled: bool = False
    after_barrier: bool = False
    hand_level: bool = False
    capacity: int = 1024
    on_refuse: Callable[[], None] | None = None
    n_fingers: int | None = None

    def __post_init__(self) -> None:
        if self.hand_level and len(self.fingers) != 1:
            raise ValueError(f"input {self.name}: a hand-level input fills one finger slot")

    def decode(self, payload: bytes) -> Any:
        """A payload of the stream as its message: ProtoError (the driver's inbox counts it
        rejected) for a malformed one and for per-finger rows of another hand."""
        return self.msg_type.decode(payload, n_fingers=self.n_fingers)

    def finger_of(self, msg: Any) -> int:
        """The finger slot a message fills."""
        return self.fingers[0] if self.hand_level else msg.finger

    def tick_needed(self, k: int) -> int | None:
        """The tick whose messages the node needs at lockstep tick ``k``, or None."""
        t = k - self.lag
        return t if t >= 0 and t % self.every == 0 else None


@dataclasses.dataclass
class Tick:
    """What one step sees. ``fresh[name]``: the messages received for this step (lockstep:
    the tick's, in finger order; realtime: every admitted one since the last step, in
    arrival order). ``t_next_ns`` stamps what the step produces about the end of its
    period (lockstep: the next tick's control time; realtime: the clock now, as ``t_ns``).
    ``latest[name]``: per finger, the newest message (None before the
    first) and ``received_s[name]`` when it arrived on ``now_s``'s clock: realtime, the
    loop's own :class:`~qddhand.services.shell.pacer.ScheduledClock` (a stall of this process does
    not age its inputs); lockstep, the monotonic clock. ``ending``: realtime, why
    the session ends after this step ('' while it runs). ``lost``: services whose
    liveliness token vanished. ``k``: lockstep, the tick; realtime, the node's own steps
    times ``period_ticks`` (a stall pauses it, as it pauses physics). The dicts are the
    driver's: views valid during the step only (copy what must outlive it)."""

    k: int
    t_ns: int
    t_next_ns: int
    now_s: float
    fresh: dict[str, list[Any]]
    latest: dict[str, list[Any]]
    received_s: dict[str, list[float]]
    lost: frozenset[str] = frozenset()
    ending: str = ""
    used: Callable[[int], None] = lambda t_ns: None  # an input stamped t_ns is in use

    def one(self, name: str) -> Any:
        """The single finger's newest message of input ``name`` (None before the first)."""
        (msg,) = self.latest[name]
        return msg


class EventPort:
    """A node's event stream: each event published on ``hand/{id}/event/{source}`` and
    logged as a warning (safety trips are events: docs/design.md §8)."""

    def __init__(self, bus: Any, log: Any, source: str) -> None:
        """``bus``: the service's :class:`~qddhand.services.shell.bus.Bus`."""
        self.pub = bus.publisher(keys.event(bus.cfg.hand_id, source))
        self.log, self.source = log, source

    def warn(self, tick: Tick, kind: str, finger: int, detail: str) -> None:
        self.pub.put(
            m.Event(
                tick=tick.k,
                t_ns=tick.t_ns,
                source=self.source,
                kind=kind,
                finger=finger,
                detail=detail,
            )
        )
        self.log.warning(detail, kind=kind)


class Node:
    """A service's logic; see the module docstring. ``period_ticks``: it steps every so many
    physics ticks. ``steps``: realtime, how many steps the run lasts (None: until
    ``ends_with`` ends the session). ``linger_for``: once ``ends_with`` has gone, keep
    stepping until this service has gone too (at most ``LINGER_S`` x ``linger_factor``: 2 for
    a node that must outlive another that lingers itself), so it ends first and
    does not read this one's exit as a fault. ``stop_ends_session``: a stop signal ends the
    session through one last step (``Tick.ending``) instead of stopping the process at once.
    Every node subclasses it: the built-in services' and a user's (``qddhand node``) alike."""

    inputs: tuple[Input, ...] = ()
    period_ticks: int = 1
    steps: int | None = None
    ends_with: str = ""
    linger_for: str = ""
    linger_factor: int = 1
    stop_ends_session: bool = False

    def start(self, tick: Tick) -> None:
        """Before the first step (physics: after its start barrier)."""

    def step(self, tick: Tick) -> str:
        """One step; returns the state health reports (``running``, ``fault``, ``done``)."""
        raise NotImplementedError(f"{type(self).__name__}.step")

    def finish(self, tick: Tick) -> None:
        """After the last step (``tick.fresh`` is empty)."""
