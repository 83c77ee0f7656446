"""Task kind ``press``: one fingertip presses into a surface, the other finger holds."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from hand_model.params import N_FINGERS, finger_index
from hand_model.tables import entry, require, vector
from services.coordinator.impedance import FingerEstimate, FingerGoal
from services.coordinator.tasks.base import DEFAULT_GAINS, Task


class OneFingerTask(Task):
    """Base of the presses: ``finger`` (default 0) works toward ``x_d_m`` (required,
    Cartesian, m); the other finger holds its start pose with ``hold_k_n_m`` /
    ``hold_b_ns_m``."""

    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {"finger", "hold_k_n_m", "hold_b_ns_m"}

    def __init__(self, spec: Mapping[str, Any]) -> None:
        super().__init__(spec)
        self.finger = entry(spec, "task", "finger", 0, finger_index)
        require(spec, ("x_d_m",), "task")
        self.press_target = entry(spec, "task", "x_d_m", check=vector, n=2)
        self.other = 1 - self.finger
        k, b = DEFAULT_GAINS["cartesian"]
        self.k[self.other] = entry(spec, "task", "hold_k_n_m", k, vector, n=2, minimum=0.0)
        self.b[self.other] = entry(spec, "task", "hold_b_ns_m", b, vector, n=2, minimum=0.0)


class PressTask(OneFingerTask):
    """``finger`` presses toward ``x_d_m``, a point past the surface, reached over ``ramp_s``
    (phase ``approach``), and stays there (``press``)."""

    name = "press"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        self.phase = "approach" if t_s - self.t0 < self.ramp_s else "press"
        out = []
        for f in range(N_FINGERS):
            target = (
                self.ramp(t_s, self.start[f], self.press_target)
                if f == self.finger
                else self.start[f]
            )
            out.append(self.goal(f, target))
        return out
