import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from qddhand.hand_model.efficiency import peak_efficiency_force_n, static_press_supply_current_a
from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.impedance import cartesian_impedance, joint_impedance, max_fingertip_force_n
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import DEFAULT_PARAMS, load_params
from qddhand.hand_model.transmission import Differential

P = DEFAULT_PARAMS
REF = P.press_reference_joint_rad
DOWN = (0.0, -1.0)


def test_cartesian_impedance_is_paper_equation() -> None:
    jac = np.array([[0.01, 0.02], [-0.03, 0.04]])
    tau = cartesian_impedance(jac, (0.1, -0.2), (0.5, 0.1), (0.11, -0.25), (100, 200), (2, 3))
    force = np.array([100 * 0.01 - 2 * 0.5, 200 * -0.05 - 3 * 0.1])
    np.testing.assert_allclose(tau, jac.T @ force)


def test_joint_impedance() -> None:
    tau = joint_impedance((0.1, 0.2), (1.0, -1.0), (0.3, 0.1), (2.0, 4.0), (0.1, 0.2))
    np.testing.assert_allclose(tau, [2.0 * 0.2 - 0.1, 4.0 * -0.1 + 0.2])


def test_max_fingertip_force_is_8_2_n() -> None:
    for finger in (0, 1):
        assert max_fingertip_force_n(P, finger, REF, DOWN) == pytest.approx(8.2, rel=0.02)


@given(
    theta=st.tuples(st.floats(-0.6, 1.9), st.floats(0.05, 2.4)),
    direction=st.floats(-math.pi, math.pi),
)
def test_max_force_saturates_one_motor(theta: tuple, direction: float) -> None:
    u = np.array([math.cos(direction), math.sin(direction)])
    force = max_fingertip_force_n(P, 0, theta, u)
    jac = FingerKinematics.from_params(P.fingers[0]).jacobian(theta)
    diff = Differential.from_params(P)
    tau_q = diff.motor_torque_from_joint_torque(jac.T @ (force * u))
    assert np.abs(tau_q).max() == pytest.approx(P.motor.torque_limit_nm, rel=1e-9)


def test_max_force_singular_and_bad_direction() -> None:
    # straight finger, force along the finger: carried by the links
    assert max_fingertip_force_n(P, 0, (0.0, 0.0), (0.0, 1.0)) == math.inf
    with pytest.raises(HandModelError):
        max_fingertip_force_n(P, 0, REF, (0.0, 0.0))


def test_efficiency_peak_just_over_2_n() -> None:
    peak = peak_efficiency_force_n(P, 0, REF, DOWN)
    assert 1.5 < peak < 3.0
    assert peak == pytest.approx(2.2, abs=0.05)
    forces = np.linspace(0.1, 8.2, 500)
    efficiency = [f / static_press_supply_current_a(P, 0, REF, DOWN, f) for f in forces]
    assert forces[int(np.argmax(efficiency))] == pytest.approx(peak, abs=0.02)
    idle = static_press_supply_current_a(P, 0, REF, DOWN, 0.0)
    assert idle == P.motor.quiescent_current_a


def test_current_limit_derivation() -> None:
    unit = load_params(overrides={"motor.current_limit_a": 1.0})
    per_amp = max_fingertip_force_n(unit, 0, REF, DOWN)
    assert round(8.2 / per_amp, 2) == P.motor.current_limit_a
