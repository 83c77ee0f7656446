"""Gravity load of a finger (the coordinator's gravity compensation; physics' statics).

By default gravity acts along hand -Y (the hand hangs palm-down, as in most experiments of
the paper); ``down_hand`` gives another direction in the hand frame, e.g. from the arm's
kinematics when it turns the hand (coin pick: hand palm-vertical, gravity along -X).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from qddhand.hand_model.params import FingerParams

G_M_S2 = 9.81


DOWN_HAND = (0.0, -1.0)  # gravity's direction in the hand frame (X, Y) by default


def gravity_torque_nm(
    finger: FingerParams,
    theta: Sequence[float],
    g_m_s2: float = G_M_S2,
    down_hand: Sequence[float] = DOWN_HAND,
) -> tuple[float, float]:
    """Joint torques (N*m) that hold the finger still against gravity: dV/dtheta.

    Link masses at mid-length, the tip mass at the fingertip. ``down_hand``: gravity's
    direction in the finger plane (hand X, Y); its length is 1, or less when the plane is
    tilted (only the in-plane part loads the joints). With u = down_hand, a mass m at
    distance r along a link at absolute angle a has V = -g m u . p, p = (side r sin a,
    -r cos a) from joint 1, so dV/da = -g m r (u_y sin a + side u_x cos a); for u = (0, -1)
    that is g m r sin a (hanging straight down at a = 0).
    """
    t1, t12 = float(theta[0]), float(theta[0]) + float(theta[1])
    ux, uy = float(down_hand[0]), float(down_hand[1])
    l1, l2 = finger.link1_m, finger.link2_m
    m_link, m_tip = finger.link_mass_kg, finger.tip_mass_kg

    def lever(a: float) -> float:
        return -(uy * math.sin(a) + finger.side * ux * math.cos(a))

    g2 = g_m_s2 * (m_link * l2 / 2.0 + m_tip * l2) * lever(t12)
    g1 = g_m_s2 * (m_link * l1 / 2.0 + (m_link + m_tip) * l1) * lever(t1) + g2
    return (g1, g2)
