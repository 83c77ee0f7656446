"""Experiment 6, regrasp by palm push: the verdict over the real stack and its metrics."""

from __future__ import annotations

import pytest
from helpers import phase_changes, run_scenario

from qddhand.proto import messages as msg
from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.schedules import palm_regrasp_schedule
from qddhand.services.coordinator.tasks import make_task
from qddhand.services.physics.judges import make_judge

REPEATS = 5


@pytest.mark.stack
def test_palm_push_slides_the_object_along_the_tips_and_gravity_resets_it(hand_id, tmp_path):
    res = run_scenario("palm_regrasp", hand_id, tmp_path, record=False)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    phases = [p.split(" -> ")[1] for p in phase_changes(res)]
    assert phases[:2] == ["approach", "settle"]
    assert phases[2:] == [f"{p}{i}" for i in range(REPEATS) for p in ("push", "return", "rest")]
    assert m["repeats"] == REPEATS
    for i in range(REPEATS):
        assert m[f"to_palm{i}_mm"] >= 2.0  # carried up to the palm (3 mm gap)
        assert m[f"slide{i}_mm"] >= 5.0  # then slid along the tips
        assert m[f"reset{i}_mm"] <= 1.0  # back in the same place between the tips
        assert m[f"back{i}_mm"] <= 1.0  # and in the hand
    assert m["max_drift_mm"] < 15.0  # never dropped


def _truth(k, obj_y_m, tips_y_m):
    o = msg.ObjectState(
        name="cylinder",
        position_m=(0.0, 0.0, 0.25 + obj_y_m),
        orientation_xyzw=(0, 0, 0, 1),
        contact_force_n=0.5,
    )
    return msg.GroundTruth(
        tick=k,
        t_ns=k * 1_000_000,
        wrist_position_m=(0.0, 0.0, 0.25),
        fingertip_m=((-0.01, tips_y_m), (0.01, tips_y_m)),
        joint_angle_rad=((0, 0), (0, 0)),
        scale_force_n=0.0,
        finger_contact_force_n=(0.5, 0.5),
        objects=(o,),
    )


@pytest.mark.parametrize("case", ["pass", "no_reset", "dropped"])
def test_regrasp_judge_measures_slide_reset_and_drop(case):
    task = load_scenario("palm_regrasp").task
    make_task(task, 2)  # the scenario's task table is valid
    judge = make_judge({"kind": "palm_regrasp", "object": "cylinder"}, 1e-3, task=task)
    schedule = palm_regrasp_schedule(task)
    for k in range(round(schedule[-1][3] * 1e3) + 10):
        t = k * 1e-3
        obj, tips = -0.023, -0.048
        for i, (a, b, c, _) in enumerate(schedule):
            if a <= t < b:  # carried 3 mm up, then the tips slide 6 mm further along it
                u = (t - a) / (b - a)
                tips = -0.048 + 0.009 * u
                obj = -0.023 + min(0.003, 0.009 * u)
            elif b <= t < c:
                tips, obj = -0.039, -0.020
            if case == "no_reset" and i == 2 and t >= c:
                obj = -0.021  # 2 mm off its place in this repeat's rest
            if case == "dropped" and t >= schedule[3][0]:
                obj = -0.1
        judge.observe(_truth(k, obj, tips))
    ok, why, m = judge.evaluate()
    assert m["slide0_mm"] == pytest.approx(6.0, abs=0.05)
    assert m["to_palm0_mm"] == pytest.approx(3.0, abs=0.01)
    if case == "pass":
        assert ok, why
        assert m["max_reset_mm"] == pytest.approx(0.0, abs=1e-6)
    elif case == "no_reset":
        assert not ok and "not reset" in why
        assert m["reset2_mm"] == pytest.approx(2.0) and m["back2_mm"] == pytest.approx(2.0)
    else:
        assert not ok and "dropped" in why
