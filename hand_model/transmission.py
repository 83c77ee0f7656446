"""The finger's differential drive: motor angles q <-> joint angles theta (paper eqs.)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.params import HandParams


def _vector2(values: Sequence[float]) -> np.ndarray:
    vector = np.asarray(values, dtype=float)
    if vector.shape != (2,):
        raise HandModelError(f"expected 2 values (got shape {vector.shape})")
    return vector


def _frozen(matrix: np.ndarray) -> np.ndarray:
    matrix.setflags(write=False)
    return matrix


class Differential:
    """theta = D q with D = [[1/(2 n1), -1/(2 n1)], [1/(2 n1 n2), 1/(2 n1 n2)]] (paper).

    n1 is the belt reduction, n2 the bevel reduction of joint 2. Angles in rad, velocities
    in rad/s (the map is linear, so the same methods apply), torques in Nm."""

    def __init__(self, n1: float, n2: float) -> None:
        if n1 == 0.0 or n2 == 0.0:
            raise HandModelError(f"n1 and n2 must be non-zero (got {n1}, {n2})")
        self.n1 = float(n1)
        self.n2 = float(n2)
        a = 1.0 / (2.0 * n1)
        b = 1.0 / (2.0 * n1 * n2)
        self.D = _frozen(np.array([[a, -a], [b, b]]))
        self._D_inv = _frozen(np.array([[n1, n1 * n2], [-n1, n1 * n2]]))

    @classmethod
    def from_params(cls, params: HandParams) -> Differential:
        return cls(params.n1, params.n2)

    def joint_from_motor(self, q: Sequence[float]) -> np.ndarray:
        """Joint angles (or velocities) from motor angles (or velocities): D q."""
        return self.D @ _vector2(q)

    def motor_from_joint(self, theta: Sequence[float]) -> np.ndarray:
        """Motor angles (or velocities) from joint angles (or velocities): D^-1 theta."""
        return self._D_inv @ _vector2(theta)

    def motor_torque_from_joint_torque(self, tau_theta: Sequence[float]) -> np.ndarray:
        """tau_q = D^T tau_theta (virtual work; the paper's equation for tau_q), Nm."""
        return self.D.T @ _vector2(tau_theta)

    def joint_torque_from_motor_torque(self, tau_q: Sequence[float]) -> np.ndarray:
        """tau_theta = D^-T tau_q = [[n1, -n1], [n1 n2, n1 n2]] tau_q, Nm."""
        return self._D_inv.T @ _vector2(tau_q)

    def reflected_rotor_inertia_kgm2(self, rotor_inertia_kgm2: float) -> np.ndarray:
        """Diagonal of the two rotors' inertia seen in joint space, kg m^2.

        Kinetic energy 0.5 J (qdot1^2 + qdot2^2) with qdot = D^-1 thetadot, i.e.
        qdot1 = n1 td1 + n1 n2 td2 and qdot2 = -n1 td1 + n1 n2 td2; the cross terms
        +-2 n1^2 n2 td1 td2 cancel, leaving 0.5 J (2 n1^2 td1^2 + 2 n1^2 n2^2 td2^2):
        the joint inertia is diag(2 n1^2 J, 2 n1^2 n2^2 J)."""
        n1, n2 = self.n1, self.n2
        j = float(rotor_inertia_kgm2)
        return np.array([2.0 * n1 * n1 * j, 2.0 * n1 * n1 * n2 * n2 * j])
