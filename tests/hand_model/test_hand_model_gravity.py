"""Gravity compensation for any direction of gravity in the hand frame (``down_hand``)."""

import math

import numpy as np
import pytest

from qddhand.hand_model.gravity import gravity_torque_nm
from qddhand.hand_model.params import DEFAULT_PARAMS

P = DEFAULT_PARAMS


def potential_j(f: int, theta, down_hand, g=9.81) -> float:
    """-g m u . p summed over the link centres and the tip (hand frame, from the geometry)."""
    fp = P.fingers[f]
    t1, t12 = theta[0], theta[0] + theta[1]

    def point(r1, r2):  # r1 along link 1, r2 along link 2
        x_l = r1 * math.cos(t1) + r2 * math.cos(t12)
        y_l = r1 * math.sin(t1) + r2 * math.sin(t12)
        return np.array([fp.side * y_l, -x_l])

    l1, l2, m, tip = fp.link1_m, fp.link2_m, fp.link_mass_kg, fp.tip_mass_kg
    masses = [(m, point(l1 / 2, 0.0)), (m, point(l1, l2 / 2)), (tip, point(l1, l2))]
    return -g * sum(mi * float(np.dot(down_hand, pi)) for mi, pi in masses)


@pytest.mark.parametrize("down", [(0.0, -1.0), (-1.0, 0.0), (0.6, 0.8), (0.3, -0.4)])
@pytest.mark.parametrize("f", [0, 1])
def test_gravity_torque_is_the_gradient_of_the_potential(f, down):
    for theta in [(0.0, 0.0), (-0.5, 1.3), (0.7, 2.0)]:
        eps = 1e-6
        grad = [
            (potential_j(f, np.add(theta, d), down) - potential_j(f, np.subtract(theta, d), down))
            / (2 * eps)
            for d in ((eps, 0.0), (0.0, eps))
        ]
        got = gravity_torque_nm(P.fingers[f], theta, down_hand=down)
        assert got == pytest.approx(grad, abs=1e-8)
    assert gravity_torque_nm(P.fingers[f], (0.3, 0.9)) == gravity_torque_nm(
        P.fingers[f], (0.3, 0.9), down_hand=(0.0, -1.0)
    )
