"""Judge kind ``wave_tracked``: every ground-truth fingertip within ``tol_m`` (default
2 mm) of the wave its ``wave`` task commands, from ``settle_s`` (default 0.2 s) after the
ramp to the end of the run (max error); the measured y amplitude is reported too."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import entry
from qddhand.proto import messages as m
from qddhand.services.physics.judges.base import Judge
from qddhand_wave.schedule import Wave


class WaveTrackedJudge(Judge):
    name = "wave_tracked"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, task=None, params=None) -> None:
        super().__init__(spec, dt_s)
        if task is None or task.get("kind") != "wave":
            raise TableError("task.kind must be wave for a wave_tracked judge")
        self.dt_s = dt_s
        self.wave = Wave.from_task(task, params.n_fingers)
        self.tol_m = entry(spec, "success", "tol_m", 0.002, positive=True)
        self.from_s = self.wave.ramp_s + entry(spec, "success", "settle_s", 0.2, minimum=0.0)
        self.err = [0.0] * params.n_fingers
        self.ys: list[list[float]] = [[] for _ in range(params.n_fingers)]

    def observe(self, truth: m.GroundTruth) -> None:
        t = truth.tick * self.dt_s  # the task starts at the first tick (lockstep)
        if t < self.from_s:
            return
        for f, tip in enumerate(truth.fingertip_m):
            self.err[f] = max(self.err[f], math.dist(tip, self.wave.target(f, t)))
            self.ys[f].append(tip[1])

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        if not self.ys[0]:
            return False, f"the run ended before {self.from_s:g} s: nothing judged", {}
        metrics = {}
        for f, ys in enumerate(self.ys):
            metrics[f"finger{f}_max_error_mm"] = self.err[f] * 1e3
            metrics[f"finger{f}_amplitude_mm"] = (max(ys) - min(ys)) / 2 * 1e3
        worst = max(self.err)
        reason = f"worst fingertip error {worst * 1e3:.2f} mm (tolerance {self.tol_m * 1e3:.2f} mm)"
        return worst <= self.tol_m, reason, metrics
