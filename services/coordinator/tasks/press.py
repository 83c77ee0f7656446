"""Task kind ``press``: one fingertip presses into a surface, the other fingers hold."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.hand_model.params import finger_index
from qddhand.hand_model.tables import entry, require, vector
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import DEFAULT_GAINS, Task


class OneFingerTask(Task):
    """Base of the presses: ``finger`` (default 0) works toward ``x_d_m`` (required,
    Cartesian, m); every other finger holds its start pose with ``hold_k_n_m`` /
    ``hold_b_ns_m``."""

    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {"finger", "hold_k_n_m", "hold_b_ns_m"}

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        self.finger = entry(spec, "task", "finger", 0, finger_index, n_fingers=n_fingers)
        require(spec, ("x_d_m",), "task")
        self.press_target = entry(spec, "task", "x_d_m", check=vector, n=2)
        k, b = DEFAULT_GAINS["cartesian"]
        hold_k = entry(spec, "task", "hold_k_n_m", k, vector, n=2, minimum=0.0)
        hold_b = entry(spec, "task", "hold_b_ns_m", b, vector, n=2, minimum=0.0)
        for f in self.fingers:
            if f != self.finger:
                self.k[f], self.b[f] = hold_k, hold_b

    def holding(self, target: tuple[float, float]) -> list[FingerGoal]:
        """``finger``'s goal at ``target``, every other finger's at its start pose."""
        return [self.goal(f, target if f == self.finger else self.start[f]) for f in self.fingers]


class PressTask(OneFingerTask):
    """``finger`` presses toward ``x_d_m``, a point past the surface, reached over ``ramp_s``
    (phase ``approach``), and stays there (``press``)."""

    name = "press"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        self.phase = "approach" if t_s - self.t0 < self.ramp_s else "press"
        return self.holding(self.ramp(t_s, self.start[self.finger], self.press_target))
