"""Planar 2R finger kinematics in the hand frame (see hand_model.params for the frame)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from qddhand.hand_model.errors import HandModelError, UnreachableError
from qddhand.hand_model.params import FingerParams

# Relative slack on the annulus bounds, so targets produced by fk() at full stretch or
# full fold are accepted despite rounding.
_REACH_TOLERANCE = 1e-9


class FingerKinematics:
    """Forward/inverse kinematics and Jacobian of one finger; lengths m, angles rad."""

    def __init__(
        self, link1_m: float, link2_m: float, base_xy_m: Sequence[float], side: int
    ) -> None:
        self.link1_m = float(link1_m)
        self.link2_m = float(link2_m)
        self.base_x_m = float(base_xy_m[0])
        self.base_y_m = float(base_xy_m[1])
        self.side = int(side)

    @classmethod
    def from_params(cls, finger: FingerParams) -> FingerKinematics:
        return cls(finger.link1_m, finger.link2_m, finger.base_xy_m, finger.side)

    def _to_hand(self, x_local: float, y_local: float) -> np.ndarray:
        return np.array([self.base_x_m + self.side * y_local, self.base_y_m - x_local])

    def link_points(self, theta: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hand-frame positions (m) of joint 1, joint 2 and the fingertip."""
        t1, t12 = theta[0], theta[0] + theta[1]
        elbow_x = self.link1_m * math.cos(t1)
        elbow_y = self.link1_m * math.sin(t1)
        tip_x = elbow_x + self.link2_m * math.cos(t12)
        tip_y = elbow_y + self.link2_m * math.sin(t12)
        return self._to_hand(0.0, 0.0), self._to_hand(elbow_x, elbow_y), self._to_hand(tip_x, tip_y)

    def fk(self, theta: Sequence[float]) -> np.ndarray:
        """Fingertip position in the hand frame, m, shape (2,)."""
        return self.link_points(theta)[2]

    def jacobian(self, theta: Sequence[float]) -> np.ndarray:
        """dx/dtheta in the hand frame, m/rad, shape (2, 2)."""
        t1, t12 = theta[0], theta[0] + theta[1]
        c2 = self.link2_m * math.cos(t12)
        s2 = self.link2_m * math.sin(t12)
        c = self.link1_m * math.cos(t1) + c2
        s = self.link1_m * math.sin(t1) + s2
        # x = base_x + side * y_l  ->  d/dt = side * d(y_l)/dt ; y = base_y - x_l
        return np.array([[self.side * c, self.side * c2], [s, s2]])

    def ik(self, x: Sequence[float], elbow: int = +1) -> np.ndarray:
        """Joint angles (rad) placing the fingertip at hand-frame `x` (m).

        elbow=+1 gives theta2 >= 0 (the natural curl), -1 the mirrored branch. Joint limits
        are not applied. Raises UnreachableError outside the annulus |L1-L2|..L1+L2."""
        if elbow not in (1, -1):
            raise HandModelError(f"elbow must be +1 or -1 (got {elbow})")
        x_local = self.base_y_m - float(x[1])
        y_local = self.side * (float(x[0]) - self.base_x_m)
        l1, l2 = self.link1_m, self.link2_m
        r = math.hypot(x_local, y_local)
        r_min, r_max = abs(l1 - l2), l1 + l2
        slack = _REACH_TOLERANCE * r_max
        if not (r_min - slack <= r <= r_max + slack):  # also rejects NaN
            raise UnreachableError(
                f"target ({float(x[0]):.6g}, {float(x[1]):.6g}) m is {r:.6g} m from joint 1; "
                f"reach is {r_min:.6g}..{r_max:.6g} m"
            )
        cos_t2 = (r * r - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        t2 = elbow * math.acos(min(1.0, max(-1.0, cos_t2)))
        t1 = math.atan2(y_local, x_local) - math.atan2(l2 * math.sin(t2), l1 + l2 * math.cos(t2))
        t1 = math.remainder(t1, 2.0 * math.pi)
        return np.array([t1, t2])
