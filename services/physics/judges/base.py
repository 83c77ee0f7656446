"""The base of every judge: it observes every GroundTruth of the run (physics owns the
truth; pure code) and returns a Verdict at the end.

Parameters come from the scenario's ``[success]`` table, checked by
:mod:`qddhand.hand_model.tables` with paths ``success.<key>``; ``window_s`` (default 0.5 s) is how
much of the end of the run the base keeps in ``samples``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.tables import entry
from qddhand.proto import messages as m


class Judge:
    name = "judge"
    #: a judge that also needs the encoder readings (motor currents) sets this; physics
    #: then calls ``observe_encoder`` with each (the coordinator never sees truth)
    needs_encoders = False

    def __init__(self, spec: Mapping[str, Any], dt_s: float) -> None:
        window_s = entry(spec, "success", "window_s", 0.5, positive=True)
        self.window = max(1, round(window_s / dt_s))
        self.samples: deque = deque(maxlen=self.window)

    def observe(self, truth: m.GroundTruth) -> None:
        self.samples.append(truth)

    def observe_encoder(self, enc: m.EncoderReading) -> None:
        pass

    def verdict(self, scenario: str, tick: int, t_ns: int) -> m.Verdict:
        passed, reason, metrics = self.evaluate()
        return m.Verdict(
            tick=tick, t_ns=t_ns, scenario=scenario, passed=passed, reason=reason, metrics=metrics
        )

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        raise NotImplementedError


def outcome(
    fails: list[str], why: str, metrics: dict[str, float]
) -> tuple[bool, str, dict[str, float]]:
    """``evaluate()``'s result: passed when nothing failed; the reason lists the failures
    first, then what was measured."""
    return not fails, ("failed: " + "; ".join(fails) + "; " if fails else "") + why, metrics
