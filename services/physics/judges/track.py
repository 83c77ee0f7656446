"""Judge kind ``track``: every finger's fingertip within ``tol_m`` of ``targets_m`` (one
[x_m, y_m] per finger of the hand, each in its finger's plane) over the last ``window_s``
(max error)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.tables import array, entry, require, vector
from qddhand.services.physics.judges.base import Judge


class TrackJudge(Judge):
    name = "track"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, params: Any, **_: Any) -> None:
        super().__init__(spec, dt_s)
        require(spec, ("targets_m",), "success")
        n = params.n_fingers
        targets = entry(spec, "success", "targets_m", check=array, of="pairs (one per finger)", n=n)
        self.targets = [vector(t, f"success.targets_m[{f}]", 2) for f, t in enumerate(targets)]
        self.tol_m = entry(spec, "success", "tol_m", 0.001, minimum=0.0)

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        metrics = {}
        worst = 0.0
        for f, target in enumerate(self.targets):
            err = max(math.dist(t.fingertip_m[f], target) for t in self.samples)
            metrics[f"finger{f}_error_mm"] = err * 1e3
            worst = max(worst, err)
        passed = worst <= self.tol_m
        reason = f"worst fingertip error {worst * 1e3:.2f} mm (tolerance {self.tol_m * 1e3:.2f} mm)"
        return passed, reason, metrics
