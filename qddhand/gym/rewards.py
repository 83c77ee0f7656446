"""Reward and termination of an episode, from the scenario's success criterion
(docs/how-to/train-a-policy.md).

Each step's reward is a dense shaping term computed on the ground truth of the control tick
(the reward may see the truth; the observation does not, unless privileged). The episode's
last step adds the verdict of the scenario's judge, physics' own on every tick's truth: +1
passed, -1 failed. By the judge's kind (``[success] kind``):

- ``contact_force`` (press, press_max, ...): ``-|F - F*| / F*``, the scale force F against
  ``target_n`` (with ``objects``: their mean contact force); never terminates early.
- ``grasp`` (hold_ball, ...): ``clip(lift / min_lift_m, 0, 1) - min(drift / max_drift_m, 1)``,
  the object's rise above and its horizontal distance from where it was at the first step;
  terminates (reward -1) once it has fallen ``FALLEN_M`` below that height.
- any other kind: 0 each step, the verdict alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from qddhand.proto import messages as m

#: How far below its first height an object has fallen, m.
FALLEN_M = 0.01


class Shaping:
    """The verdict alone: 0 each step, never terminates."""

    def reset(self) -> None:
        """Before an episode's first step."""

    def step(self, truth: m.GroundTruth) -> tuple[float, bool]:
        """This step's reward and whether the episode is over (terminated)."""
        return 0.0, False


class ContactForceShaping(Shaping):
    def __init__(self, success: Mapping[str, Any]) -> None:
        self.target_n = float(success["target_n"])
        self.objects = frozenset(success.get("objects") or ())

    def step(self, truth: m.GroundTruth) -> tuple[float, bool]:
        if self.objects:
            forces = [o.contact_force_n for o in truth.objects if o.name in self.objects]
            force = sum(forces) / max(len(forces), 1)
        else:
            force = truth.scale_force_n
        return -abs(force - self.target_n) / self.target_n, False


class GraspShaping(Shaping):
    def __init__(self, success: Mapping[str, Any]) -> None:
        self.name = str(success["object"])
        self.min_lift_m = float(success.get("min_lift_m") or 0.002)
        self.max_drift_m = float(success.get("max_drift_m", 0.02)) or 0.02
        self.start: tuple[float, float, float] | None = None

    def reset(self) -> None:
        self.start = None

    def step(self, truth: m.GroundTruth) -> tuple[float, bool]:
        o = next((o for o in truth.objects if o.name == self.name), None)
        if o is None:
            return 0.0, False
        x, y, z = o.position_m
        if self.start is None:
            self.start = (x, y, z)
        x0, y0, z0 = self.start
        if z < z0 - FALLEN_M:
            return -1.0, True
        lift = min(max((z - z0) / self.min_lift_m, 0.0), 1.0)
        drift = min(math.hypot(x - x0, y - y0) / self.max_drift_m, 1.0)
        return lift - drift, False


def make_shaping(success: Mapping[str, Any]) -> Shaping:
    """The shaping of a scenario's ``[success]`` table (see the module docstring)."""
    kind = success.get("kind")
    if kind == "contact_force":
        return ContactForceShaping(success)
    if kind == "grasp":
        return GraspShaping(success)
    return Shaping()


def verdict_reward(verdict: m.Verdict | None) -> float:
    """The last step's bonus: +1 passed, -1 failed or no verdict."""
    return 1.0 if verdict is not None and verdict.passed else -1.0
