"""Task kind ``wave``: each fingertip follows a sine in y with Cartesian impedance."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import Task
from qddhand_wave.schedule import Wave


class WaveTask(Task):
    """Ramp to ``x_d_m`` (phase ``ramp``), then wave in y (``wave``): :mod:`.schedule`."""

    name = "wave"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {"amplitude_m", "freq_hz"}

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        self.wave = Wave.from_task(spec, n_fingers)

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        t = t_s - self.t0
        self.phase = "ramp" if t < self.ramp_s else "wave"
        if t < self.ramp_s:
            return [
                self.goal(f, self.ramp(t_s, self.start[f], self.wave.centres[f]))
                for f in self.fingers
            ]
        return [self.goal(f, self.wave.target(f, t)) for f in self.fingers]
