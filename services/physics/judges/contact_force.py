"""Judge kind ``contact_force``: mean ``scale_force_n`` over the last ``window_s`` within
``tol_frac`` of ``target_n``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hand_model.tables import entry, require
from services.physics.judges.base import Judge


class ContactForceJudge(Judge):
    name = "contact_force"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, **_: Any) -> None:
        super().__init__(spec, dt_s)
        require(spec, ("target_n",), "success")
        self.target_n = entry(spec, "success", "target_n", positive=True)
        self.tol_frac = entry(spec, "success", "tol_frac", 0.05, minimum=0.0)

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        forces = [t.scale_force_n for t in self.samples]
        mean = sum(forces) / len(forces)
        std = math.sqrt(sum((f - mean) ** 2 for f in forces) / len(forces))
        err = abs(mean - self.target_n) / self.target_n
        passed = err <= self.tol_frac
        reason = (
            f"scale force {mean:.3f} N vs target {self.target_n:.3f} N "
            f"({100 * err:.1f}% off, tolerance {100 * self.tol_frac:.0f}%)"
        )
        return passed, reason, {"force_mean_n": mean, "force_std_n": std, "error_frac": err}
