"""A whole scenario is validated before any process starts (qddhand.scenario_check): every
packaged scenario passes; a bad task, judge or world key is one error line naming it, from
`qddhand run` within 2 s, with no process, recording or log directory."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import qddhand_done

from qddhand.hand_model.params import DEFAULT_PARAMS, load_params
from qddhand.scenario_check import check_scenario
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.loader import list_scenarios, load_scenario


@pytest.mark.parametrize("name", [n for n, _ in list_scenarios()])
def test_every_packaged_scenario_passes(name: str) -> None:
    hand = load_scenario(name).hand  # its own hand: the three-finger ones say so
    assert check_scenario(name, {}, load_params(hand or None)).name == name


@pytest.mark.parametrize(
    ("scenario", "overrides", "message"),
    [
        (
            "press3",
            {"world.initial_joint_rad": "[[0.0, 0.5], [0.0, 0.5]]"},
            "world.initial_joint_rad must be an array of 3 [theta1, theta2] pairs",
        ),
        (
            "hold_ball3",
            {"task.x_d_m": "[[-0.019, -0.07], [0.019, -0.07]]"},
            "task.x_d_m must be one pair, or one pair per finger: 3 for this hand (got 2)",
        ),
        (
            "press3",
            {"success.kind": "track", "success.targets_m": "[[0.0, -0.1], [0.0, -0.1]]"},
            "success.targets_m must be an array of 3 pairs",
        ),
        ("press3", {"success.objects": "[]"}, "success.objects must be a non-empty array"),
        ("press", {"hand": "three_finger"}, "world.initial_joint_rad must be an array of 3"),
    ],
)
def test_a_per_finger_array_has_the_hands_count(scenario, overrides, message) -> None:
    hand = load_scenario(scenario, overrides).hand
    with pytest.raises(ScenarioError) as e:
        check_scenario(scenario, overrides, load_params(hand))
    assert message in str(e.value)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("task.ramp_s", "[1]", "task.ramp_s must be a number (got [1])"),
        ("task.kind", "squeeze", "task.kind must be one of hold, press"),
        ("task.k_n_m", "[-1.0, 1.0]", "task.k_n_m[0] must be >= 0 (got -1.0)"),
        ("task.finger", "2", "task.finger must be <= 1 (got 2)"),
        ("task.gravity_comp", "1", "task.gravity_comp must be true or false (got 1)"),
        ("task.x_d_mm", "1", "task.x_d_mm is not a known key"),
        ("success.target_n", "0", "success.target_n must be > 0 (got 0.0)"),
        ("success.window_s", "fast", "success.window_s must be a number (got 'fast')"),
        ("world.objects", "[1]", "world.objects[0] must be a table (got 1)"),
        ("world.initial_joint_rad", "[[3.0, 0.5], [0.0, 0.5]]", "initial_joint_rad[0][0] = 3.0"),
    ],
)
def test_a_bad_key_is_named(key: str, value: str, message: str) -> None:
    with pytest.raises(ScenarioError) as e:
        check_scenario("press", {key: value}, DEFAULT_PARAMS)
    assert str(e.value).startswith("scenario press: "), e.value
    assert message in str(e.value)


def test_a_judge_that_reads_the_task_table_checks_it() -> None:
    with pytest.raises(ScenarioError, match=r"task\.stage_s must be > 0"):
        check_scenario("press_sweep", {"task.stage_s": "0"}, DEFAULT_PARAMS)
    with pytest.raises(ScenarioError, match=r"task\.kind must be palm_regrasp"):
        check_scenario("press", {"success.kind": "palm_regrasp"}, DEFAULT_PARAMS)


def test_the_hand_parameters_decide_the_joint_limits() -> None:
    wide = load_params(overrides={"fingers.0.joint_upper_rad": (3.5, 2.4)})
    over = {"world.initial_joint_rad": "[[3.0, 0.5], [0.0, 0.5]]"}
    assert check_scenario("press", over, wide).name == "press"


@pytest.mark.parametrize(
    ("value", "key"),
    [("[1]", "task.ramp_s"), ('["a",1]', "task.k_n_m"), ("[1e400,1]", "task.k_n_m")],
)
def test_run_refuses_a_bad_task_key_before_starting_anything(
    tmp_path: Path, value: str, key: str
) -> None:
    assert_refused(tmp_path, "press", key, value)


def test_run_refuses_a_per_finger_array_not_sized_by_the_hand(tmp_path: Path) -> None:
    assert_refused(tmp_path, "press3", "world.initial_joint_rad", "[[0.0,0.5],[0.0,0.5]]")


def assert_refused(tmp_path: Path, scenario: str, key: str, value: str) -> None:
    """``qddhand run SCENARIO --set KEY=VALUE``: one error line naming the key, nothing
    started (no output, no log directory) or written."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("QDD_")}
    argv = ["run", scenario, "--set", f"{key}={value}"]
    argv += ["--record-path", str(tmp_path / "r.mcap"), "--log-dir", str(tmp_path / "logs")]
    # cwd: the default recordings/ and logs/ would appear there
    r = qddhand_done(*argv, cwd=tmp_path, env=env, timeout_s=30)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert key in lines[0]
    assert r.stdout == ""  # nothing was started: the launcher prints each start
    assert list(tmp_path.iterdir()) == []
