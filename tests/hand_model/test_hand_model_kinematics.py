import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qddhand.hand_model.errors import UnreachableError
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import DEFAULT_PARAMS

FINGERS = DEFAULT_PARAMS.fingers
finger_index = st.sampled_from([0, 1])


@st.composite
def posture(draw: st.DrawFn) -> tuple[int, tuple[float, float]]:
    i = draw(finger_index)
    lower, upper = FINGERS[i].joint_lower_rad, FINGERS[i].joint_upper_rad
    return i, (draw(st.floats(lower[0], upper[0])), draw(st.floats(lower[1], upper[1])))


def test_frame_conventions() -> None:
    for i, sign in ((0, 1.0), (1, -1.0)):
        kin = FingerKinematics.from_params(FINGERS[i])
        base_x = FINGERS[i].base_xy_m[0]
        np.testing.assert_allclose(kin.fk((0.0, 0.0)), [base_x, -0.10531], atol=1e-15)
        # positive angles close toward the hand centre
        assert sign * (kin.fk((0.3, 0.3))[0] - base_x) > 0.0
        joint1, joint2, tip = kin.link_points((0.2, 0.5))
        assert math.dist(joint1, joint2) == pytest.approx(FINGERS[i].link1_m)
        assert math.dist(joint2, tip) == pytest.approx(FINGERS[i].link2_m)


@given(posture())
def test_jacobian_matches_finite_differences(sample: tuple[int, tuple[float, float]]) -> None:
    i, theta = sample
    kin = FingerKinematics.from_params(FINGERS[i])
    h = 1e-6
    numeric = np.empty((2, 2))
    for j in range(2):
        step = np.zeros(2)
        step[j] = h
        numeric[:, j] = (kin.fk(np.add(theta, step)) - kin.fk(np.subtract(theta, step))) / (2 * h)
    np.testing.assert_allclose(kin.jacobian(theta), numeric, atol=1e-8)


@given(posture())
def test_fk_of_ik_on_both_branches(sample: tuple[int, tuple[float, float]]) -> None:
    i, theta = sample
    kin = FingerKinematics.from_params(FINGERS[i])
    x = kin.fk(theta)
    for elbow in (1, -1):
        solution = kin.ik(x, elbow)
        assert np.all(np.isfinite(solution))
        assert elbow * solution[1] >= 0.0
        np.testing.assert_allclose(kin.fk(solution), x, atol=1e-9)
    natural = kin.ik(x, 1 if theta[1] >= 0 else -1)
    if abs(theta[1]) > 1e-6:  # away from full stretch the branch's solution is unique
        np.testing.assert_allclose(natural, theta, atol=1e-6)


@given(
    i=finger_index,
    angle=st.floats(-math.pi, math.pi),
    radius=st.one_of(st.floats(0.0, 0.0046), st.floats(0.1054, 1.0)),
)
def test_unreachable_raises(i: int, angle: float, radius: float) -> None:
    kin = FingerKinematics.from_params(FINGERS[i])
    base = np.asarray(FINGERS[i].base_xy_m)
    target = base + radius * np.array([math.cos(angle), math.sin(angle)])
    with pytest.raises(UnreachableError, match="reach is"):
        kin.ik(target)


def test_nan_target_raises() -> None:
    with pytest.raises(UnreachableError):
        FingerKinematics.from_params(FINGERS[0]).ik((math.nan, -0.05))
