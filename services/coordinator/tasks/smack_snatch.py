"""Task kind ``smack_snatch``: zero stiffness until a fingertip is pushed up by
``trigger_m`` relative to its free-hanging pose (from the encoders), then stiffness on and
the fingers close (docs/design.md §5)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from qddhand.hand_model.maths import smoothstep
from qddhand.hand_model.tables import entry, vector
from qddhand.services.coordinator.impedance import FingerEstimate, FingerGoal
from qddhand.services.coordinator.tasks.base import Task


class SmackSnatchTask(Task):
    """Zero stiffness while the hand comes down; close on a contact detected from the
    encoders only.

    ``free_b_ns_m`` damping (default 0.5 N s/m) keeps the stiffness-free fingers from
    swinging; the trigger fires when either fingertip's estimated y exceeds its
    free-hanging y (its pose at the start) by ``trigger_m``. Then ``k_n_m``/``b_ns_m`` come on
    and x_d goes to ``grasp_x_m`` (per finger; inside the object: the grip force is k_x times
    the difference), y_d to the fingertip's y at the trigger plus ``grasp_dy_m``, reached by a
    smooth ramp of ``close_s``. ``free_k_n_m`` (default 0) keeps a little stiffness if wanted.
    """

    name = "smack_snatch"
    SPACES = ("cartesian",)
    KNOWN = Task.KNOWN | {
        "trigger_m",
        "grasp_x_m",
        "grasp_dy_m",
        "close_s",
        "free_k_n_m",
        "free_b_ns_m",
    }

    def __init__(self, spec: Mapping[str, Any], n_fingers: int) -> None:
        super().__init__(spec, n_fingers)
        self.trigger_m = entry(spec, "task", "trigger_m", 0.005, positive=True)
        self.grasp_x = entry(spec, "task", "grasp_x_m", (0.0,) * n_fingers, vector, n=n_fingers)
        self.grasp_dy = entry(spec, "task", "grasp_dy_m", 0.0)
        self.close_s = entry(spec, "task", "close_s", 0.05, minimum=0.0)
        self.k_grasp, self.b_grasp = list(self.k), list(self.b)
        self.free_k = self.per_finger(spec, "task", "free_k_n_m", (0.0, 0.0), minimum=0.0)
        self.free_b = self.per_finger(spec, "task", "free_b_ns_m", (0.5, 0.5), minimum=0.0)
        self.t_trigger: float | None = None

    def begin(self, t_s: float, est: Sequence[FingerEstimate]) -> None:
        super().begin(t_s, est)
        self.phase = "free"

    def goals(self, t_s: float, est: Sequence[FingerEstimate]) -> list[FingerGoal]:
        if self.t_trigger is None:
            lift = [float(est[f].x_m[1]) - self.start[f][1] for f in self.fingers]
            if max(lift) >= self.trigger_m:
                self.t_trigger = t_s
                self.from_pose = [self.current(e) for e in est]
                self.grasp = [
                    (self.grasp_x[f], self.from_pose[f][1] + self.grasp_dy) for f in self.fingers
                ]
                self.phase = "close"
        if self.t_trigger is None:
            return [
                FingerGoal("cartesian", self.start[f], self.free_k[f], self.free_b[f])
                for f in self.fingers
            ]
        u = smoothstep((t_s - self.t_trigger) / self.close_s) if self.close_s > 0 else 1.0
        if u >= 1.0:
            self.phase = "hold"
        out = []
        for f in self.fingers:
            a, c = np.asarray(self.from_pose[f]), np.asarray(self.grasp[f])
            v = a + u * (c - a)
            out.append(
                FingerGoal(
                    "cartesian", (float(v[0]), float(v[1])), self.k_grasp[f], self.b_grasp[f]
                )
            )
        return out
