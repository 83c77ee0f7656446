"""Task kind ``press_sweep``: a press whose depth steps in stages (docs/design.md §5:
force vs displacement, efficiency, maximum force)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.hand_model.maths import smoothstep
from qddhand.hand_model.tables import entry
from qddhand.scenarios.schedules import press_sweep_schedule
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.press import OneFingerTask


class PressSweepTask(OneFingerTask):
    """``finger`` presses at x = ``x_d_m``'s x; y_d = ``y_d_m[i]`` during stage i (held
    ``stage_s``, :func:`qddhand.scenarios.schedules.press_sweep_schedule`).

    The approach ramp goes from the start pose to (x_d, y_d[0]) over ``ramp_s``; stage
    changes are smooth steps of ``step_s``. The other fingers hold their start poses.
    """

    name = "press_sweep"
    KNOWN = OneFingerTask.KNOWN | {"y_d_m", "stage_s", "step_s"}

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        self.x_press = self.press_target[0]
        self.schedule = press_sweep_schedule(spec)
        self.step_s = entry(spec, "task", "step_s", 0.05, minimum=0.0)

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        t = t_s - self.t0
        first = (self.x_press, self.schedule[0][2])
        if t < self.schedule[0][0]:
            self.phase = "approach"
            target = self.ramp(t_s, self.start[self.finger], first)
        else:
            i = max(j for j, s in enumerate(self.schedule) if s[0] <= t)
            self.phase = f"stage{i}"
            y = self.schedule[i][2]
            if i > 0 and self.step_s > 0:
                u = smoothstep((t - self.schedule[i][0]) / self.step_s)
                y = self.schedule[i - 1][2] + u * (y - self.schedule[i - 1][2])
            target = (self.x_press, y)
        return self.holding(target)
