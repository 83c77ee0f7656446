import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from qddhand.hand_model.params import DEFAULT_PARAMS
from qddhand.hand_model.transmission import Differential

finite = st.floats(-50.0, 50.0, allow_nan=False)
ratio = st.floats(0.2, 10.0)


def paper_matrices(n1: float, n2: float) -> tuple[np.ndarray, np.ndarray]:
    """theta = D q and tau_q = M tau_theta, typed in from the paper."""
    d = np.array([[1 / (2 * n1), -1 / (2 * n1)], [1 / (2 * n1 * n2), 1 / (2 * n1 * n2)]])
    m = np.array([[1 / (2 * n1), 1 / (2 * n1 * n2)], [-1 / (2 * n1), 1 / (2 * n1 * n2)]])
    return d, m


def check_paper(diff: Differential, n1: float, n2: float) -> None:
    d, m = paper_matrices(n1, n2)
    np.testing.assert_allclose(diff.D, d, rtol=1e-15)
    for e in np.eye(2):
        np.testing.assert_allclose(diff.joint_from_motor(e), d @ e, rtol=1e-14)
        np.testing.assert_allclose(diff.motor_torque_from_joint_torque(e), m @ e, rtol=1e-14)
    tau_theta = np.array([[n1, -n1], [n1 * n2, n1 * n2]])
    for e in np.eye(2):
        np.testing.assert_allclose(diff.joint_torque_from_motor_torque(e), tau_theta @ e)


def test_paper_matrices_default() -> None:
    diff = Differential.from_params(DEFAULT_PARAMS)
    assert (diff.n1, diff.n2) == (2.57, 1.0)
    check_paper(diff, 2.57, 1.0)


@given(n2=ratio)
def test_paper_matrices_random_n2(n2: float) -> None:
    check_paper(Differential(2.57, n2), 2.57, n2)


@given(n1=ratio, n2=ratio, q=st.tuples(finite, finite), tau=st.tuples(finite, finite))
def test_round_trips(n1: float, n2: float, q: tuple, tau: tuple) -> None:
    diff = Differential(n1, n2)
    np.testing.assert_allclose(diff.motor_from_joint(diff.joint_from_motor(q)), q, atol=1e-9)
    back = diff.motor_torque_from_joint_torque(diff.joint_torque_from_motor_torque(tau))
    np.testing.assert_allclose(back, tau, atol=1e-9)


@given(n1=ratio, n2=ratio, qdot=st.tuples(finite, finite), tau_theta=st.tuples(finite, finite))
def test_power_conservation(n1: float, n2: float, qdot: tuple, tau_theta: tuple) -> None:
    diff = Differential(n1, n2)
    thetadot = diff.joint_from_motor(qdot)
    tau_q = diff.motor_torque_from_joint_torque(tau_theta)
    scale = 1.0 + float(np.abs(tau_q).max() * np.abs(qdot).max())
    assert abs(tau_q @ np.asarray(qdot) - np.asarray(tau_theta) @ thetadot) <= 1e-12 * scale


@given(n1=ratio, n2=ratio, thetadot=st.tuples(finite, finite))
def test_reflected_inertia_is_kinetic_energy(n1: float, n2: float, thetadot: tuple) -> None:
    diff = Differential(n1, n2)
    j = 3.0e-5
    qdot = diff.motor_from_joint(thetadot)
    energy_motor = 0.5 * j * float(qdot @ qdot)
    inertia = diff.reflected_rotor_inertia_kgm2(j)
    energy_joint = 0.5 * float(inertia @ np.square(thetadot))
    assert abs(energy_motor - energy_joint) <= 1e-12 * (1.0 + energy_motor)
    np.testing.assert_allclose(inertia, [2 * n1**2 * j, 2 * n1**2 * n2**2 * j])


def test_matrices_are_read_only() -> None:
    diff = Differential(2.57, 1.0)
    assert not diff.D.flags.writeable
