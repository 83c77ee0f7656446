"""Experiment 3, form closure (joint impedance): one task, three objects, a wrist shake."""

from __future__ import annotations

import pytest
from helpers import phase_changes, run_scenario

from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.world_spec import WorldSpec, WorldSpecError

SHAKE = {"t0_s": 1.0, "cycles": 4, "frequency_hz": 4.0, "amplitude_m": [0.01, 0.0, 0.02]}


@pytest.mark.stack
@pytest.mark.parametrize(
    ("name", "max_drift_mm"),
    [("form_closure_cyl50", 1.0), ("form_closure_cyl30", 2.0), ("form_closure_box", 1.0)],
)
def test_form_closure_holds_through_a_wrist_shake(name, max_drift_mm, hand_id, tmp_path):
    res = run_scenario(name, hand_id, tmp_path, record=False)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    assert m["max_drift_mm"] < max_drift_mm  # relative to the wrist, shake included
    assert m["pulse_peak_displacement_mm"] < max_drift_mm
    assert m["lift_mm"] > 38  # the hand went up 40 mm: the object came with it
    assert m["settle_spread_mm"] < 0.1
    assert phase_changes(res)[-3:] == ["approach -> close", "close -> lock", "lock -> hold"]


@pytest.mark.stack
@pytest.mark.parametrize(
    "change",
    [
        "world.objects.cylinder.mass_kg=0.0800001",
        "world.objects.cylinder.mass_kg=0.0799999",
        "world.objects.cylinder.friction=0.50001",
        "world.objects.cylinder.friction=0.49999",
    ],
)
def test_the_30mm_cylinder_holds_with_margin(change, hand_id, tmp_path):
    """1e-6 of mass or 2e-5 of friction gives the same grasp: the bound holds by the
    grip, not by where the rounding lands (at k1 0.6 N m/rad these drifted 4.0-6.0 mm)."""
    res = run_scenario("form_closure_cyl30", hand_id, tmp_path, change, record=False)
    assert res.code == 0, res.verdict.reason
    assert res.verdict.metrics["max_drift_mm"] < 2.0


def test_one_joint_space_task_for_every_object():
    tasks = [load_scenario(n).task for n in ("form_closure_cyl50", "form_closure_cyl30")]
    assert tasks[0] == tasks[1] == load_scenario("form_closure_box").task
    assert tasks[0]["space"] == "joint"


def test_shake_is_sinusoidal_with_smooth_ends():
    wrist = WorldSpec.from_dict({"wrist": {"shake": SHAKE}}).wrist
    base = (0.0, 0.0, 0.25)
    assert wrist.position_at(0.9) == base
    assert wrist.position_at(2.0) == base  # 4 cycles at 4 Hz end at t = 2 s
    # full amplitude in the middle cycles: a crest a quarter period into cycle 2
    x, _, z = wrist.position_at(1.0 + 1.25 / 4.0)
    assert (x, z - 0.25) == pytest.approx((0.01, 0.02))
    for t in (1.0, 1.999):  # no velocity step at either end
        assert wrist.velocity_at(t) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    h = 1e-6
    for t in (1.1, 1.4, 1.9):  # velocity is the derivative of the position
        dz = (wrist.position_at(t + h)[2] - wrist.position_at(t - h)[2]) / (2 * h)
        assert wrist.velocity_at(t)[2] == pytest.approx(dz, rel=1e-4)
    with pytest.raises(WorldSpecError, match=r"world\.wrist\.shake\.cycles must be"):
        WorldSpec.from_dict({"wrist": {"shake": {**SHAKE, "cycles": 1}}})
    with pytest.raises(WorldSpecError, match=r"world\.wrist\.shake\.phase is not a known key"):
        WorldSpec.from_dict({"wrist": {"shake": {**SHAKE, "phase": 0}}})
