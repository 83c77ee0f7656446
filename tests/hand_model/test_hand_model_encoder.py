import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from qddhand.hand_model.encoder import (
    TurnCounter,
    angle_from_counts,
    counts_from_angle,
    single_turn,
)
from qddhand.hand_model.errors import HandModelError

CPR = 16384
counts = st.integers(-50 * CPR, 50 * CPR)


@given(n=counts, cpr=st.sampled_from([4, 1000, 4096, CPR]))
def test_counts_angle_round_trip(n: int, cpr: int) -> None:
    assert counts_from_angle(angle_from_counts(n, cpr), cpr) == n


@given(angle=st.floats(-300.0, 300.0))
def test_floor_quantisation(angle: float) -> None:
    n = counts_from_angle(angle, CPR)
    step = 2 * math.pi / CPR
    low = angle_from_counts(n, CPR)
    assert low - 1e-3 * step <= angle < low + step


def test_negative_angles() -> None:
    step = 2 * math.pi / CPR
    assert counts_from_angle(-0.5 * step, CPR) == -1
    assert counts_from_angle(-step, CPR) == -1
    assert counts_from_angle(-2 * math.pi, CPR) == -CPR
    assert angle_from_counts(-CPR, CPR) == pytest.approx(-2 * math.pi)
    assert single_turn(-1, CPR) == CPR - 1


@given(
    start=counts,
    moves=st.lists(st.integers(-(CPR // 2) + 1, CPR // 2 - 1), min_size=1, max_size=200),
)
def test_turn_counter_follows_many_wraps(start: int, moves: list[int]) -> None:
    counter = TurnCounter(CPR, start)
    true = start
    for move in moves:
        true += move
        assert counter.update(single_turn(true, CPR)) == true


def test_turn_counter_long_spin_both_ways() -> None:
    counter = TurnCounter(CPR)
    true = 0
    for move in [CPR // 3] * 30 + [-(CPR // 3) - 7] * 60:
        true += move
        counter.update(single_turn(true, CPR))
    assert counter.counts == true
    counter.reset(5)
    assert counter.update(6) == 6
    with pytest.raises(HandModelError):
        counter.update(CPR)
