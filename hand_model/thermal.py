"""Winding temperature of one motor and the current-limit derating it implies.

First-order model: C dT/dt = P_cu - (T - T_amb) / R_th with the copper loss
P_cu = 1.5 R (i_d^2 + i_q^2) (amplitude-invariant dq). Stepped exactly (exponential) over dt
with the loss held, so any dt is stable. Derating: full current limit below
``derate_start_c``, falling linearly to zero at ``max_winding_c`` (the paper's future work
names thermal management as the way to more torque without overheating).
"""

from __future__ import annotations

import math

from qddhand.hand_model.params import MotorParams


class WindingThermalModel:
    def __init__(self, motor: MotorParams) -> None:
        self.r_th = motor.thermal_resistance_k_per_w
        self.tau_s = motor.thermal_resistance_k_per_w * motor.thermal_capacitance_j_per_k
        self.ambient_c = motor.ambient_c
        self.start_c = motor.derate_start_c
        self.max_c = motor.max_winding_c
        self.loss_w_per_a2 = 1.5 * motor.phase_resistance_ohm
        self.reset()

    def reset(self, temperature_c: float | None = None) -> None:
        self.temperature_c = self.ambient_c if temperature_c is None else temperature_c

    def step(self, i_d_a: float, i_q_a: float, dt_s: float) -> float:
        """Advance by dt_s with these currents; returns the winding temperature, degC."""
        steady = self.ambient_c + self.loss_w_per_a2 * (i_d_a * i_d_a + i_q_a * i_q_a) * self.r_th
        a = math.exp(-dt_s / self.tau_s)
        self.temperature_c = steady + (self.temperature_c - steady) * a
        return self.temperature_c

    def derate(self) -> float:
        """Fraction of the current limit allowed now, in [0, 1]."""
        t = self.temperature_c
        if t <= self.start_c:
            return 1.0
        return max(0.0, (self.max_c - t) / (self.max_c - self.start_c))
