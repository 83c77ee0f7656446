"""Coordinator tasks: the hold task's pre-grasp (joint-space opening first, then the Cartesian
closing ramp) and the direction of gravity in the hand frame."""

from __future__ import annotations

import numpy as np
from pytest import approx, raises

from qddhand.services.coordinator.impedance import FingerEstimate
from qddhand.services.coordinator.tasks import make_task

SPEC = {
    "kind": "hold",
    "x_d_m": [[-0.019, -0.070], [0.019, -0.070]],
    "ramp_s": 0.5,
    "pregrasp_theta_rad": [-0.48, 1.02],
    "pregrasp_s": 0.4,
}


def _est(theta, x):
    zero = np.zeros(2)
    return FingerEstimate(np.array(theta), zero, np.array(x), zero, np.eye(2))


def test_hold_opens_to_the_pregrasp_posture_then_closes_from_where_it_got():
    task = make_task(SPEC, 2)
    sagged = [_est((-0.19, -0.19), (-0.069, -0.101)), _est((-0.19, -0.19), (0.069, -0.101))]
    task.begin(1.0, sagged)
    assert task.phase == "pregrasp"
    start, mid = task.goals(1.0, sagged), task.goals(1.2, sagged)
    assert [g.space for g in start] == ["joint", "joint"]
    assert start[0].target == (-0.19, -0.19) and mid[0].target == approx((-0.335, 0.415))
    opened = [_est((-0.48, 1.02), (-0.0395, -0.0919)), _est((-0.48, 1.02), (0.0395, -0.0919))]
    closing = task.goals(1.4, opened)
    assert task.phase == "ramp" and [g.space for g in closing] == ["cartesian", "cartesian"]
    assert closing[1].target == (0.0395, -0.0919)
    task.goals(1.9, opened)
    assert task.phase == "hold" and task.goals(2.0, opened)[1].target == approx((0.019, -0.070))


def test_task_gravity_direction_parameter():
    assert make_task({"kind": "hold"}, 2).down_hand == (0.0, -1.0)
    assert make_task({"kind": "hold", "gravity_dir_hand": [-1, 0]}, 2).down_hand == (-1.0, 0.0)
    with raises(ValueError, match="gravity_dir_hand must not be longer than 1"):
        make_task({"kind": "hold", "gravity_dir_hand": [2.0, 0.0]}, 2)
