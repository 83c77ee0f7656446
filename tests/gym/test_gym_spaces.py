"""The env's pure parts: the action spaces and their commands, the observation's phases,
the reward shaping (qddhand.gym.spaces, qddhand.gym.rewards)."""

from __future__ import annotations

import numpy as np
import pytest

from qddhand.gym.rewards import FALLEN_M, GraspShaping, make_shaping, verdict_reward
from qddhand.gym.spaces import MAX_PHASES, ActionMap, Observer
from qddhand.hand_model.params import DEFAULT_PARAMS
from qddhand.proto import messages as m
from qddhand.services.coordinator.impedance import FingerEstimate
from qddhand.services.coordinator.tasks import make_task

TASK = {"kind": "press", "x_d_m": [-0.0039, -0.105], "k_n_m": [100.0, 100.0]}


def actions(kind):
    return ActionMap(DEFAULT_PARAMS, make_task(TASK, DEFAULT_PARAMS.n_fingers), kind)


def at_rest(theta=(0.0, 0.8)):
    j = np.eye(2)
    return FingerEstimate(np.array(theta), np.zeros(2), np.zeros(2), np.zeros(2), j)


@pytest.mark.parametrize("kind", ["cartesian", "joint", "torque"])
def test_an_action_outside_the_box_is_clipped_and_its_torques_limited(kind):
    a = actions(kind)
    row = a.check(a.space.high * 10)[0]
    assert np.array_equal(row, a.space.high[0])
    tau = a.torques(0, at_rest(), row)
    assert max(abs(t) for t in tau) <= a.core.torque_limit_nm + 1e-12


def test_the_torque_box_is_each_joints_reach_within_the_motor_limit():
    a = actions("torque")
    limit, to_joint = a.core.torque_limit_nm, a.core.diff.joint_torque_from_motor_torque
    for i in range(2):  # the motors at their limit, signed to add up on joint i
        best = to_joint(limit * np.sign([to_joint(e)[i] for e in np.eye(2)]))
        assert best[i] == pytest.approx(a.space.high[0][i], rel=1e-6)


@pytest.mark.parametrize(
    "bad, why",
    [
        (np.zeros((2, 3)), "got shape"),
        (np.array([[np.inf, 0.0], [0.0, 0.0]]), "NaN or infinite"),
        (np.array([[1 + 1j, 0], [0, 0]]), "real numbers"),
        ("fast", "real numbers"),
    ],
)
def test_a_bad_action_names_the_expected_space(bad, why):
    with pytest.raises(ValueError, match=r"a Box of shape \(2, 2\) \(fingertip targets") as e:
        actions("cartesian").check(bad)
    assert why in str(e.value)


def test_an_unknown_action_kind_is_refused():
    with pytest.raises(ValueError, match="cartesian, joint, torque"):
        actions("velocity")


def test_phases_are_numbered_in_the_order_they_occur():
    o = Observer(DEFAULT_PARAMS, 0, 1.0, privileged=False)
    names = ["approach", "press", "approach", *[f"p{i}" for i in range(12)]]
    got = [o.phase_index(p) for p in names]
    assert got[:3] == [0, 1, 0] and max(got) == MAX_PHASES - 1
    o.reset()
    assert o.phase_index("press") == 0


def truth(z, x=0.0, force=0.0):
    ball = m.ObjectState(
        name="ball", position_m=(x, 0.0, z), orientation_xyzw=(0, 0, 0, 1), contact_force_n=0.0
    )
    return m.GroundTruth(
        tick=0, t_ns=0, wrist_position_m=(0.0, 0.0, 0.25), fingertip_m=((0.0, 0.0),) * 2,
        joint_angle_rad=((0.0, 0.0),) * 2, scale_force_n=force,
        finger_contact_force_n=(0.0, 0.0), objects=(ball,),
    )  # fmt: skip


def test_the_grasp_shaping_rewards_lift_punishes_drift_and_ends_on_a_fall():
    s = GraspShaping({"kind": "grasp", "object": "ball", "min_lift_m": 0.002, "max_drift_m": 0.002})
    assert s.step(truth(0.16)) == (0.0, False)
    assert s.step(truth(0.162)) == (1.0, False)  # lifted, in place
    r, done = s.step(truth(0.162, x=0.001))
    assert r == pytest.approx(0.5) and not done
    assert s.step(truth(0.16 - FALLEN_M - 1e-4)) == (-1.0, True)


def test_the_press_shaping_is_the_force_error_and_the_verdict_a_bonus():
    s = make_shaping({"kind": "contact_force", "target_n": 2.0})
    assert s.step(truth(0.1, force=1.5)) == (pytest.approx(-0.25), False)
    assert make_shaping({"kind": "track"}).step(truth(0.1)) == (0.0, False)
    v = m.Verdict(tick=1, t_ns=1, scenario="press", passed=True, reason="", metrics={})
    assert verdict_reward(v) == 1.0 and verdict_reward(None) == -1.0
