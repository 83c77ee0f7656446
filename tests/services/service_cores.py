"""Builders for driving the services' pure cores directly, shared by the test_services_*
modules: the tick period, a coordinator on a hold task, the boards' encoder readings."""

from __future__ import annotations

from qddhand.hand_model.params import DEFAULT_PARAMS as P
from qddhand.services.coordinator.controller import Coordinator

DT = 1e-3


def encoder_readings(board_pair, k):
    return [b.reading(k, k * 1_000_000) for b in board_pair]


def hold_coordinator(**task):
    spec = {"kind": "hold", "x_d_m": [[-0.0104, -0.0989], [0.0104, -0.0989]], **task}
    return Coordinator(P, spec, DT)
