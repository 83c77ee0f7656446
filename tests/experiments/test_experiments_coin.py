"""Experiment 7, coin pick at a table edge: the verdict over the real stack and its metrics."""

from __future__ import annotations

import math

import pytest
from helpers import phase_changes, run_scenario

from qddhand.proto import messages as msg
from qddhand.scenarios.world_spec import WorldSpec, WorldSpecError
from qddhand.services.physics.judges import make_judge


@pytest.mark.stack
def test_coin_is_slid_to_the_edge_pinched_and_lifted(hand_id, tmp_path):
    res = run_scenario("coin_pick", hand_id, tmp_path, record=False)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    assert phase_changes(res) == [
        "approach -> slide",
        "slide -> hold",  # finger 0 found the edge from its encoders
        "hold -> pinch",
        "pinch -> lift",
        "lift -> done",
    ]
    assert m["slide_mm"] >= 20  # from 13 mm before the edge to half over it
    assert m["sliding_s"] >= 0.4
    # constant normal force while sliding: 1.0 N commanded; finger 1's own weight is
    # compensated (task.gravity_dir_hand: the arm knows the hand's orientation)
    assert m["slide_normal_force_n"] == pytest.approx(1.0, rel=0.1)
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


def _truth(k, coin_m, wrist_m, tips_m, force_n):
    coin = msg.ObjectState(
        name="coin", position_m=coin_m, orientation_xyzw=(0, 0, 0, 1), contact_force_n=force_n
    )
    return msg.GroundTruth(
        tick=k,
        t_ns=k * 1_000_000,
        wrist_position_m=wrist_m,
        fingertip_m=tips_m,
        joint_angle_rad=((0, 0), (0, 0)),
        scale_force_n=0.0,
        finger_contact_force_n=(force_n, force_n),
        objects=(coin,),
    )


@pytest.mark.parametrize("dropped", [False, True])
def test_coin_judge_measures_slide_and_lift_on_ground_truth(dropped):
    spec = {"kind": "coin_pick", "object": "coin", "up": [1, 0, 0], "min_lift_m": 0.02}
    judge = make_judge({**spec, "min_slide_m": 0.015}, 1e-3)
    wrist, tips = (0.0, 0.0, 0.25), ((-0.013, -0.085), (0.013, -0.085))
    for k in range(500):  # 25 mm along the table at 50 mm/s, pressed with 1.2 N
        judge.observe(_truth(k, (0.005, 0.0, 0.165 + 5e-5 * k), wrist, tips, 1.2))
    wrist, tips = (0.03, 0.0, 0.27), ((0.002, -0.06), (0.018, -0.06))
    coin = (-0.05, 0.0, 0.2) if dropped else (0.04, 0.0, 0.21)
    for k in range(500, 800):
        judge.observe(_truth(k, coin, wrist, tips, 0.0 if dropped else 1.5))
    ok, why, m = judge.evaluate()
    assert m["slide_mm"] == pytest.approx(24.95)
    assert m["sliding_s"] == pytest.approx(0.5, abs=0.002)
    assert m["slide_normal_force_n"] == pytest.approx(1.2)
    if dropped:
        assert not ok
        assert "not lifted" in why and "not gripped" in why and "not between" in why
    else:
        assert ok, why
        assert m["lift_mm"] == pytest.approx(35.0)
        assert m["tip_segment_u"] == pytest.approx(0.5)
        assert m["tip_segment_offset_mm"] == pytest.approx(0.0, abs=1e-6)
