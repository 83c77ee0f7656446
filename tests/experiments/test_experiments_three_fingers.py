"""The three-finger hand (hand_model/hands/three_finger.toml: fingers at 0, 120 and 240 deg)
and the four-finger one (90 deg apart) end to end in lockstep on the real stack (a foc
service per finger): press3/press4 press every scale with its own finger, hold_ball3 holds
a free ball off its stand, and the Foxglove export of the recording draws the three
fingers in their turned planes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import run_scenario
from mcap.reader import make_reader

from qddhand.hand_model.params import load_params
from qddhand.recorder.cli import main
from qddhand.recorder.reader import open_recording

THREE = load_params("three_finger")
MM = 1e-3


def last_truth(res):
    return [m for k, _, m in open_recording(res.record_path).decoded() if k.endswith("/truth")][-1]


@pytest.mark.stack
@pytest.mark.parametrize("n", [3, 4])
def test_pressN_every_finger_presses_its_own_scale(hand_id, tmp_path, n):
    """press3 on the three-finger hand, press4 on the four-finger one (the most fingers)."""
    res = run_scenario(f"press{n}", hand_id, tmp_path)
    assert res.code == 0, res.verdict.reason
    m = res.verdict.metrics
    for f in range(n):  # k_y * 1 cm = 1.0 N on each (0.7 % off measured; judged within 5 %)
        assert m[f"scale{f}_force_mean_n"] == pytest.approx(1.0, rel=0.02)
    rec = open_recording(res.record_path)
    assert rec.n_fingers == n
    assert {f"hand/{hand_id}/finger/{f}/encoder" for f in range(n)} <= set(rec.channels)
    t = last_truth(res)
    assert t.scale_force_n == pytest.approx(float(n), rel=0.02)
    assert all(f == pytest.approx(1.0, rel=0.02) for f in t.finger_contact_force_n)


@pytest.mark.stack
def test_hold_ball3_holds_a_free_ball_with_three_fingertips(hand_id, tmp_path):
    res = run_scenario("hold_ball3", hand_id, tmp_path)
    assert res.code == 0, res.verdict.reason
    m = res.verdict.metrics
    assert m["lift_mm"] > 5.0 and m["max_drift_mm"] < 0.5  # 7.5 mm and 0.05 mm measured
    t = last_truth(res)
    assert all(f > 1.0 for f in t.finger_contact_force_n)  # each finger squeezes (1.36 N)
    ball = np.array(t.objects[0].position_m) - t.wrist_position_m
    assert math.hypot(ball[0], ball[1]) < MM  # centred between the three tips

    out = tmp_path / "hold_ball3.fox.mcap"
    assert main(["export", res.record_path, "--foxglove", "-o", str(out)]) == 0
    with open(out, "rb") as f:
        docs = [
            (c.topic, json.loads(msg.data))
            for _, c, msg in make_reader(f).iter_messages(log_time_order=True)
            if c.topic in ("/scene", "/desired")
        ]
    scene = next(d for topic, d in reversed(docs) if topic == "/scene")
    tips = {e["id"]: e for e in scene["entities"]}
    desired = next(d for topic, d in reversed(docs) if topic == "/desired")
    marks = {e["id"]: e for e in desired["entities"]}
    for f, finger in enumerate(THREE.fingers):
        (x, y), (c, s) = t.fingertip_m[f], finger.plane_axis
        tip = vec(tips[f"finger{f}/tip"]["spheres"][0]["pose"]["position"])
        truth = np.add(t.wrist_position_m, (c * x, s * x, y))
        assert np.linalg.norm(tip - truth) < MM, f  # the scene's last update: < 33 ms old
        # the coordinator's target (-19 mm, -70 mm) of finger f, in the palm frame
        mark = vec(marks[f"finger{f}/desired"]["spheres"][0]["pose"]["position"])
        assert np.allclose(mark, (-0.019 * c, -0.019 * s, -0.070), atol=1e-9), f


def vec(d):
    return np.array([d["x"], d["y"], d["z"]])
