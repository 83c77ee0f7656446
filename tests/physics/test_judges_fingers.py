"""The judges for a hand of any finger count (pure code, synthetic ground truth): per-finger
arrays sized by the hand, per-scale forces, a grasp's drift in 3D, two-finger-only kinds."""

from __future__ import annotations

import pytest

from qddhand.hand_model.params import load_params
from qddhand.proto import messages as m
from qddhand.services.errors import ConfigError
from qddhand.services.physics.judges import make_judge

THREE = load_params("three_finger")


def truth(k, tips, objects=(), forces=None):
    n = len(tips)
    return m.GroundTruth(
        tick=k,
        t_ns=k * 1_000_000,
        wrist_position_m=(0.0, 0.0, 0.25),
        fingertip_m=tuple(tips),
        joint_angle_rad=((0.0, 0.5),) * n,
        scale_force_n=sum(o.contact_force_n for o in objects),
        finger_contact_force_n=tuple(forces or (0.0,) * n),
        objects=tuple(objects),
    )


def obj(name, position_m=(0.0, 0.0, 0.18), force_n=0.0):
    return m.ObjectState(
        name=name, position_m=position_m, orientation_xyzw=(0, 0, 0, 1), contact_force_n=force_n
    )


def test_each_scale_is_judged_on_its_own():
    spec = {"kind": "contact_force", "objects": ["s0", "s1", "s2"], "target_n": 1.0}
    judge = make_judge(spec, 1e-3, params=THREE)
    for k in range(600):
        scales = [obj("s0", force_n=1.01), obj("s1", force_n=0.99), obj("s2", force_n=1.2)]
        judge.observe(truth(k, [(0.0, -0.1)] * 3, scales))
    passed, reason, metrics = judge.evaluate()
    assert not passed and reason.startswith("failed: s2 20.0% off")
    assert metrics["s0_force_mean_n"] == pytest.approx(1.01)
    assert metrics["error_frac"] == pytest.approx(0.2)


def test_track_targets_one_per_finger_of_the_hand():
    spec = {"kind": "track", "targets_m": [[-0.02, -0.09]] * 3, "tol_m": 0.001}
    judge = make_judge(spec, 1e-3, params=THREE)
    for k in range(10):
        judge.observe(truth(k, [(-0.02, -0.09), (-0.0205, -0.09), (-0.02, -0.0915)]))
    passed, _, metrics = judge.evaluate()
    assert not passed and set(metrics) == {f"finger{f}_error_mm" for f in range(3)}
    assert metrics["finger2_error_mm"] == pytest.approx(1.5)
    with pytest.raises(ConfigError, match=r"success\.targets_m must be an array of 3 pairs"):
        make_judge({**spec, "targets_m": [[0.0, -0.1]] * 2}, 1e-3, params=THREE)


def test_a_grasp_drifts_in_3d():
    """A ball held by fingers in three planes may move along world Y too: that counts."""
    spec = {"kind": "grasp", "object": "ball", "t_ref_s": 0.0, "max_drift_m": 0.002}
    judge = make_judge(spec, 1e-3, params=THREE)
    for k in range(100):
        y = 0.003 * k / 99  # 3 mm along world Y only
        judge.observe(truth(k, [(-0.027, -0.07)] * 3, [obj("ball", (0.0, y, 0.18))]))
    passed, reason, metrics = judge.evaluate()
    assert not passed and "dropped/slipped" in reason
    assert metrics["max_drift_mm"] == pytest.approx(3.0)


def test_coin_pick_needs_two_fingers():
    spec = {"kind": "coin_pick", "object": "coin", "min_lift_m": 0.01, "min_slide_m": 0.01}
    with pytest.raises(ConfigError, match="coin_pick needs a two-finger hand"):
        make_judge(spec, 1e-3, params=THREE)
