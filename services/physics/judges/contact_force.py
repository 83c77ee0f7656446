"""Judge kind ``contact_force``: mean ``scale_force_n`` over the last ``window_s`` within
``tol_frac`` of ``target_n``; with ``objects = [names]`` (several fingers, each on its own
scale) instead each named object's mean contact force from the hand
(``ObjectState.contact_force_n``) within ``tol_frac`` of ``target_n``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qddhand.hand_model.tables import array, entry, require, string
from qddhand.services.physics.judges.base import Judge, outcome


class ContactForceJudge(Judge):
    name = "contact_force"

    def __init__(self, spec: Mapping[str, Any], dt_s: float, **_: Any) -> None:
        super().__init__(spec, dt_s)
        require(spec, ("target_n",), "success")
        self.target_n = entry(spec, "success", "target_n", positive=True)
        self.tol_frac = entry(spec, "success", "tol_frac", 0.05, minimum=0.0)
        names = entry(spec, "success", "objects", None, array, of="object names", non_empty=True)
        self.objects = [string(n, f"success.objects[{i}]") for i, n in enumerate(names or ())]

    def evaluate(self) -> tuple[bool, str, dict[str, float]]:
        if self.objects:
            return self._evaluate_objects()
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

    def _evaluate_objects(self) -> tuple[bool, str, dict[str, float]]:
        fails, why, metrics = [], [], {}
        for name in self.objects:
            forces = [o.contact_force_n for t in self.samples for o in t.objects if o.name == name]
            if not forces:
                fails.append(f"{name} not observed")
                continue
            mean = sum(forces) / len(forces)
            err = abs(mean - self.target_n) / self.target_n
            metrics[f"{name}_force_mean_n"] = mean
            metrics[f"{name}_error_frac"] = err
            if err > self.tol_frac:
                fails.append(f"{name} {100 * err:.1f}% off")
            why.append(f"{name} {mean:.3f} N")
        worst = max((v for k, v in metrics.items() if k.endswith("_error_frac")), default=1.0)
        metrics["error_frac"] = worst
        reason = (
            f"{', '.join(why)} vs target {self.target_n:.3f} N each "
            f"(worst {100 * worst:.1f}% off, tolerance {100 * self.tol_frac:.0f}%)"
        )
        return outcome(fails, reason, metrics)
