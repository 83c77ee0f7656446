"""How a run's realtime loops kept their deadlines, from their health messages (pure).

A loop with a deadline (physics, each board, the coordinator) counts a period over 1.5
nominal as a miss (:class:`~services.shell.health.LoopStats`) and reports the total in each
health message, with its period statistics over a window. :class:`DeadlineTally` folds the
messages of a run, in any order, into one :class:`LoopOutcome` per loop; ``qddhand run``
prints them after a realtime run and ``qddhand info`` for a realtime recording.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from proto import messages as m

#: The services whose loops have deadlines (a board is ``foc`` + its finger).
DEADLINE_SERVICES = ("physics", "foc", "coordinator")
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
    """Folds health messages (any services, any order) into each deadline loop's outcome."""

    def __init__(self) -> None:
        self._steps: dict[str, int] = {}
        self._misses: dict[str, int] = {}
        self._worst: dict[str, float] = {}

    def add(self, health: m.Health) -> None:
        name = health.service
        if name.rstrip("0123456789") not in DEADLINE_SERVICES:
            return
        steps = max(health.sent.values(), default=0)
        self._steps[name] = max(self._steps.get(name, 0), steps)
        self._misses[name] = max(self._misses.get(name, 0), health.deadline_misses)
        self._worst[name] = max(self._worst.get(name, 0.0), health.period_max_us)

    def outcomes(self) -> tuple[LoopOutcome, ...]:
        """Physics, the boards by finger, then the coordinator."""
        order = {s: i for i, s in enumerate(DEADLINE_SERVICES)}

        def rank(name: str) -> tuple[int, int]:
            kind = name.rstrip("0123456789")
            return order[kind], int(name[len(kind) :] or 0)

        names = sorted(self._steps, key=rank)
        return tuple(LoopOutcome(n, self._steps[n], self._misses[n], self._worst[n]) for n in names)


def tally(healths: Iterable[m.Health]) -> tuple[LoopOutcome, ...]:
    """The outcomes of ``healths`` (:class:`DeadlineTally`)."""
    t = DeadlineTally()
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


def hint(outcomes: Iterable[LoopOutcome]) -> str:
    """What to try when a loop missed more than :data:`MISSED_HINT` of its deadlines ('' if
    none did)."""
    late = [o.service for o in outcomes if o.missed > MISSED_HINT]
    if not late:
        return ""
    return (
        f"{', '.join(late)} missed more than {100 * MISSED_HINT:g} % of their deadlines: on a "
        "machine with fewer cores than loops, QDD_RT_PRIORITY=50 runs them under SCHED_FIFO "
        "(README, realtime; docs/design.md §9)"
    )
