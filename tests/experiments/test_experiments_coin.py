"""Experiment 7, coin pick at a table edge: the verdict over the real stack and its metrics."""

from __future__ import annotations

import math

import pytest
from conftest import run_scenario

from services.physics.world_spec import WorldSpec, WorldSpecError


@pytest.mark.stack
def test_coin_is_slid_to_the_edge_pinched_and_lifted(hand_id, tmp_path):
    res = run_scenario("coin_pick", hand_id, tmp_path, record=False)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    phases = [e.detail for e in res.events if e.kind == "phase"]
    assert phases == [
        "approach -> slide",
        "slide -> hold",  # finger 0 found the edge from its encoders
        "hold -> pinch",
        "pinch -> lift",
        "lift -> done",
    ]
    assert m["slide_mm"] >= 20  # from 13 mm before the edge to half over it
    assert m["sliding_s"] >= 0.4
    # constant normal force while sliding: 1.0 N commanded plus finger 1's own weight
    # (about 0.25 N: the coordinator's gravity model assumes hand -Y down)
    assert 1.0 <= m["slide_normal_force_n"] <= 1.4
    assert m["slide_normal_force_std_n"] < 0.1
    assert m["lift_mm"] >= 30  # rode the arm's 30 mm lift
    assert m["grip_force_n"] >= 0.5
    assert m["tip_segment_offset_mm"] < 5  # between the fingertips


def test_gravity_direction_is_normalised_and_not_zero():
    spec = WorldSpec.from_dict({"gravity_dir": [-2.0, 0.0, 0.0]})
    assert spec.gravity_dir == (-1.0, 0.0, 0.0)
    assert math.isclose(math.hypot(*WorldSpec.from_dict({}).gravity_dir), 1.0)
    with pytest.raises(WorldSpecError, match=r"world\.gravity_dir must not be the zero"):
        WorldSpec.from_dict({"gravity_dir": [0, 0, 0]})
