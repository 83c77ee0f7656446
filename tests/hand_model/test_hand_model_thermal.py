"""The winding thermal model: steady state, time constant, derating."""

from __future__ import annotations

import math

import pytest

from qddhand.hand_model.params import DEFAULT_PARAMS, ParamError, load_params
from qddhand.hand_model.thermal import WindingThermalModel

M = DEFAULT_PARAMS.motor


def test_steady_state_and_time_constant():
    t = WindingThermalModel(M)
    i = 3.0
    steady = M.ambient_c + 1.5 * M.phase_resistance_ohm * i * i * M.thermal_resistance_k_per_w
    tau = M.thermal_resistance_k_per_w * M.thermal_capacitance_j_per_k
    t.step(0.0, i, tau)  # one time constant in one exact step
    assert t.temperature_c == pytest.approx(steady - (steady - M.ambient_c) / math.e)
    for _ in range(100):
        t.step(0.0, i, tau)
    assert t.temperature_c == pytest.approx(steady)


def test_step_size_does_not_matter():
    a, b = WindingThermalModel(M), WindingThermalModel(M)
    for _ in range(1000):
        a.step(0.1, 4.0, 0.01)
    b.step(0.1, 4.0, 10.0)
    assert a.temperature_c == pytest.approx(b.temperature_c)


def test_derating_is_linear_between_the_limits():
    t = WindingThermalModel(M)
    assert t.derate() == 1.0
    t.reset((M.derate_start_c + M.max_winding_c) / 2)
    assert t.derate() == pytest.approx(0.5)
    t.reset(M.max_winding_c + 10)
    assert t.derate() == 0.0


def test_inconsistent_thermal_limits_are_refused():
    with pytest.raises(ParamError, match="derate_start_c"):
        load_params(overrides={"motor.derate_start_c": 200.0})
