"""How a run's realtime loops kept their deadlines, from their health messages (pure).

A loop with a deadline (physics, each board, the coordinator) counts a period over 1.5
nominal as a miss (:class:`~qddhand.services.shell.health.LoopStats`) and reports the total in each
health message, with its period statistics over a window. :class:`DeadlineTally` folds the
messages of a run, in any order, into one :class:`LoopOutcome` per loop; ``qddhand run``
prints them after a realtime run and ``qddhand info`` for a realtime recording.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.proto import messages as m
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.topology import service_graph

#: Above this share of missed deadlines the run's report suggests the realtime policy
#: (issue #13's target for the 1 kHz loops).
MISSED_HINT = 0.005


@dataclasses.dataclass(frozen=True)
class LoopOutcome:
    """One loop over a run: ``steps`` (the most messages it published on any one stream:
    every step publishes one on the loop's own), deadline ``misses``, and the longest
    period any of its health messages saw, µs."""

    service: str
    steps: int
    misses: int
    worst_period_us: float

    @property
    def missed(self) -> float:
        """The share of its steps that missed their deadline (0 before any step)."""
        return self.misses / self.steps if self.steps else 0.0


class DeadlineTally:
    """Folds health messages (any services, any order) into each deadline loop's outcome:
    the totals only grow, so each figure is the largest any message reported. ``loops``:
    the loops with deadlines, in the order they are reported (the graph's loop nodes:
    :func:`loops_of`); the others' health (the recorder's, a router's) is left out."""

    def __init__(self, loops: Iterable[str] | None = None) -> None:
        self._order = {n: i for i, n in enumerate(loops_of(None) if loops is None else loops)}
        self._loops: dict[str, LoopOutcome] = {}

    def add(self, health: m.Health) -> None:
        name = health.service
        if name not in self._order:
            return
        steps = max(health.sent.values(), default=0)
        was = self._loops.get(name) or LoopOutcome(name, 0, 0, 0.0)
        self._loops[name] = LoopOutcome(
            name,
            max(was.steps, steps),
            max(was.misses, health.deadline_misses),
            max(was.worst_period_us, health.period_max_us),
        )

    def outcomes(self) -> tuple[LoopOutcome, ...]:
        """In the order of ``loops`` (the graph's: physics, the boards, the coordinator)."""
        return tuple(self._loops[n] for n in sorted(self._loops, key=self._order.__getitem__))


def loops_of(graph: Graph | None) -> list[str]:
    """The loops with deadlines of ``graph`` (None: compose.yaml's, every profile, the most
    fingers): its nodes with ``sched: loop``."""
    g = graph or service_graph("", None, MAX_FINGERS)
    return [n.name for n in g.nodes.values() if n.sched == "loop"]


def tally(
    healths: Iterable[m.Health], loops: Iterable[str] | None = None
) -> tuple[LoopOutcome, ...]:
    """The outcomes of ``healths`` (:class:`DeadlineTally`)."""
    t = DeadlineTally(loops)
    for h in healths:
        t.add(h)
    return t.outcomes()


def describe(outcomes: Iterable[LoopOutcome]) -> list[str]:
    """One line per loop: the share and count of missed deadlines, the worst period."""
    return [
        f"{o.service:<12} {100 * o.missed:6.2f} % of {o.steps} deadlines missed "
        f"({o.misses}), worst period {o.worst_period_us / 1e3:.1f} ms"
        for o in outcomes
    ]


def hint(outcomes: Iterable[LoopOutcome], rt_priority: int = 0) -> str:
    """What to try when a loop missed more than :data:`MISSED_HINT` of its deadlines ('' if
    none did); ``rt_priority``: the loops' SCHED_FIFO priority (0: normal scheduling)."""
    late = [o.service for o in outcomes if o.missed > MISSED_HINT]
    if not late:
        return ""
    what = f"{', '.join(late)} missed more than {100 * MISSED_HINT:g} % of their deadlines"
    if rt_priority:
        return (
            f"{what} under SCHED_FIFO {rt_priority}: the machine has fewer free cores than "
            "the loops need (docs/how-to/run-realtime.md; docs/design.md §9)"
        )
    return (
        f"{what} at normal scheduling: --rt-priority 50 runs the loops under SCHED_FIFO (the "
        "default with more cores than loops; it needs CAP_SYS_NICE or an rtprio limit, and on "
        "fewer cores it starves the rest: docs/how-to/run-realtime.md)"
    )
