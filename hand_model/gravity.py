"""Gravity load of a finger (the coordinator's gravity compensation; physics' statics).

The hand frame's Y is vertical (up) in every experiment of the paper, so gravity acts along
-Y; a real deployment on an arm would rotate ``g`` into the hand frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hand_model.params import FingerParams

G_M_S2 = 9.81


def gravity_torque_nm(
    finger: FingerParams, theta: Sequence[float], g_m_s2: float = G_M_S2
) -> tuple[float, float]:
    """Joint torques (N*m) that hold the finger still against gravity: dV/dtheta.

    Link masses at mid-length, the tip mass at the fingertip. At theta = 0 the finger hangs
    straight down, so the potential is V = -g sum(m_i * depth_i) with depth = L cos(angle).
    """
    t1, t2 = float(theta[0]), float(theta[1])
    l1, l2 = finger.link1_m, finger.link2_m
    m_link, m_tip = finger.link_mass_kg, finger.tip_mass_kg
    s1, s12 = math.sin(t1), math.sin(t1 + t2)
    g2 = g_m_s2 * (m_link * l2 / 2.0 + m_tip * l2) * s12
    g1 = g_m_s2 * (m_link * l1 / 2.0 + (m_link + m_tip) * l1) * s1 + g2
    return (g1, g2)
