"""The wave both the task commands and the judge measures, read from the ``[task]`` table.

Every finger's fingertip ramps from its start to its centre ``x_d_m`` (Cartesian, m, one
pair or one per finger) over ``ramp_s``, then follows y = centre_y + ``amplitude_m`` *
sin(2 pi ``freq_hz`` (t - ramp_s)), t in task time (s).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.tables import entry, require
from qddhand.scenarios.schedules import ramp_s
from qddhand.services.coordinator.tasks.base import per_finger


@dataclasses.dataclass(frozen=True)
class Wave:
    centres: list[tuple[float, ...]]
    amplitude_m: float
    freq_hz: float
    ramp_s: float

    @classmethod
    def from_task(cls, task: Mapping[str, Any], n_fingers: int) -> Wave:
        require(task, ("x_d_m",), "task")
        return cls(
            entry(task, "task", "x_d_m", check=per_finger, n_fingers=n_fingers),
            entry(task, "task", "amplitude_m", 0.005, minimum=0.0, maximum=0.02),
            entry(task, "task", "freq_hz", 1.0, positive=True, maximum=5.0),
            ramp_s(task),
        )

    def target(self, f: int, t_s: float) -> tuple[float, float]:
        """Finger ``f``'s fingertip target at task time ``t_s`` once the ramp is over."""
        x, y = self.centres[f]
        phase = 2 * math.pi * self.freq_hz * max(0.0, t_s - self.ramp_s)
        return (x, y + self.amplitude_m * math.sin(phase))
