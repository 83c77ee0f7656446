"""scenarios.loader: packaged scenarios, --set overrides and every refusal."""

from __future__ import annotations

from pathlib import Path

import pytest

from qddhand.scenarios import loader as sc
from qddhand.scenarios.errors import ScenarioError

NAMES = [n for n, _ in sc.list_scenarios()]

VALID = """\
name = "mini"
description = "a minimal valid scenario"
duration_s = 0.5
[clock]
dt_s = 0.002
impedance_every = 2
[task]
kind = "hold"
[success]
kind = "track"
"""


def _file(tmp_path: Path, text: str, name: str = "mini.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _error(name_or_path: str, overrides: dict | None = None) -> str:
    with pytest.raises(ScenarioError) as ei:
        sc.load_scenario(name_or_path, overrides)
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def test_list_scenarios() -> None:
    rows = sc.list_scenarios()
    assert {"press", "hold"} <= set(NAMES)
    assert sorted(NAMES) == NAMES
    for name, desc in rows:
        assert desc, name
        assert not desc.startswith("(invalid TOML"), name


@pytest.mark.parametrize("name", NAMES)
def test_every_packaged_scenario_loads(name: str) -> None:
    s = sc.load_scenario(name)
    assert s.name == name  # the name matches the file name
    assert s.duration_s > 0
    assert 1e-5 <= s.dt_s <= 0.01
    assert 1 <= s.impedance_every <= 100
    assert s.n_ticks == round(s.duration_s / s.dt_s) > 0
    assert s.dt_ns == round(s.dt_s * 1e9)
    assert s.task["kind"]
    assert s.success["kind"]
    assert Path(s.source).name == f"{name}.toml"
    assert s.raw["task"] is s.task or s.raw["task"] == s.task
    # loading by path gives the same scenario
    assert sc.load_scenario(s.source).task == s.task


def test_press_values() -> None:
    s = sc.load_scenario("press")
    assert s.task["kind"] == "press"
    assert s.success["kind"] == "contact_force"
    assert s.n_ticks == 2500
    assert s.dt_ns == 1_000_000


def test_overrides_number_list_string_nested() -> None:
    s = sc.load_scenario(
        "press",
        {
            "duration_s": "2",
            "task.k_n_m": "[50.0, 60.0]",
            "task.x_d_m": "[0.0,-0.09]",
            "task.space": "joint",  # not a TOML value: kept as a string
            "task.label": '"quoted"',
            "task.extra.depth": "3",  # nested new table
            "success.window_s": "0.25",
            "clock.impedance_every": "10",
        },
    )
    assert s.duration_s == 2.0
    assert s.task["k_n_m"] == [50.0, 60.0]
    assert s.task["x_d_m"] == [0.0, -0.09]
    assert s.task["space"] == "joint"
    assert s.task["label"] == "quoted"
    assert s.task["extra"] == {"depth": 3}
    assert s.success["window_s"] == 0.25
    assert s.impedance_every == 10
    assert s.task["kind"] == "press"  # untouched keys stay
    assert s.n_ticks == 2000


def test_apply_overrides_does_not_mutate_input() -> None:
    raw = {"task": {"kind": "hold", "k": 1}}
    out = sc.apply_overrides(raw, {"task.k": "2", "task.new.x": "true"})
    assert raw == {"task": {"kind": "hold", "k": 1}}
    assert out == {"task": {"kind": "hold", "k": 2, "new": {"x": True}}}


def test_override_into_non_table_fails() -> None:
    msg = _error("press", {"task.kind.sub": "1"})
    assert "task.kind.sub" in msg
    assert "'kind' is not a table" in msg
    assert "not a table" in _error("press", {"world.objects.x": "1"})  # objects is a list


def test_unknown_scenario_lists_known() -> None:
    msg = _error("nosuchscenario")
    assert "'nosuchscenario'" in msg
    for n in NAMES:
        assert n in msg


def test_missing_scenario_file(tmp_path: Path) -> None:
    path = str(tmp_path / "gone.toml")
    msg = _error(path)
    assert path in msg
    assert "does not exist" in msg
    assert "does not exist" in _error("some/dir/press")


def test_unknown_top_level_key_in_override() -> None:
    msg = _error("press", {"colour": "red"})
    assert "--set colour" in msg
    assert "'colour'" in msg
    assert "'bogus'" in _error("press", {"bogus.deep.key": "1"})


def test_unknown_top_level_key_in_file(tmp_path: Path) -> None:
    path = _file(tmp_path, VALID + "\n[zzz]\nx = 1\n")
    msg = _error(path)
    assert path in msg
    assert "unknown key 'zzz'" in msg


def test_valid_file(tmp_path: Path) -> None:
    s = sc.load_scenario(_file(tmp_path, VALID))
    assert (s.name, s.duration_s, s.dt_s, s.impedance_every) == ("mini", 0.5, 0.002, 2)
    assert s.n_ticks == 250
    assert s.world == {}


@pytest.mark.parametrize(
    ("value", "expect"),
    [
        ("0", "duration_s must be within"),
        ("-1", "duration_s must be within"),
        ("nan", "duration_s must be within"),
        ("abc", "abc"),  # read as a string, float() fails
        ("[1.0]", "scenario"),
        ("{a = 1}", "scenario"),
    ],
)
def test_bad_duration(value: str, expect: str) -> None:
    msg = _error("press", {"duration_s": value})
    assert msg.startswith("scenario "), msg
    assert expect in msg


def test_infinite_duration_is_refused() -> None:
    _error("press", {"duration_s": "inf"})


def test_missing_duration(tmp_path: Path) -> None:
    path = _file(tmp_path, VALID.replace("duration_s = 0.5\n", ""))
    assert "duration_s must be within" in _error(path)


@pytest.mark.parametrize(
    ("key", "value", "expect"),
    [
        ("clock.dt_s", "0.1", "clock.dt_s"),
        ("clock.dt_s", "1e-6", "clock.dt_s"),
        ("clock.dt_s", "nan", "clock.dt_s"),
        ("clock.dt_s", "fast", "fast"),
        ("clock.impedance_every", "0", "clock.impedance_every"),
        ("clock.impedance_every", "101", "clock.impedance_every"),
        ("clock.impedance_every", "often", "often"),
    ],
)
def test_bad_clock(key: str, value: str, expect: str) -> None:
    assert expect in _error("press", {key: value})


def test_clock_not_a_table_is_refused() -> None:
    _error("press", {"clock": "5"})


@pytest.mark.parametrize("table", ["task", "success"])
def test_missing_table(tmp_path: Path, table: str) -> None:
    # rename the table so the file lacks it (the kind line moves into [world])
    path = _file(tmp_path, VALID.replace(f"[{table}]\n", "[world]\n"))
    msg = _error(path)
    assert f"[{table}] with a kind is required" in msg
    assert path in msg


@pytest.mark.parametrize("table", ["task", "success"])
def test_table_without_kind_or_not_a_table(table: str) -> None:
    for value in ("5", "[1]", '"text"'):
        assert f"[{table}] with a kind is required" in _error("press", {table: value})


def test_table_without_kind(tmp_path: Path) -> None:
    path = _file(tmp_path, VALID.replace('[task]\nkind = "hold"', "[task]\nk = 1"))
    assert "[task] with a kind is required" in _error(path)


def test_invalid_toml_file(tmp_path: Path) -> None:
    path = _file(tmp_path, "name = [unclosed\n")
    msg = _error(path)
    assert "invalid TOML" in msg
    assert path in msg


def test_the_scenarios_hand() -> None:
    assert sc.load_scenario("press").hand == ""  # the paper's two-finger hand
    assert sc.load_scenario("press3").hand == sc.load_scenario("hold_ball3").hand == "three_finger"
    assert sc.load_scenario("press", {"hand": "three_finger"}).hand == "three_finger"
    assert "hand must be a hand's name or path (got 3)" in _error("press", {"hand": "3"})


def test_hand_params_come_from_params_else_the_scenario_else_the_paper(tmp_path: Path) -> None:
    from qddhand.hand_model.params import DEFAULT_PARAMS
    from qddhand.services.errors import ConfigError
    from qddhand.services.shell.config import resolve
    from qddhand.services.shell.params import hand_params

    def params(**env: str):
        return hand_params(resolve("physics", env={f"QDD_{k.upper()}": v for k, v in env.items()}))

    assert params() == DEFAULT_PARAMS  # press: no hand key
    assert params(scenario="press3").n_fingers == 3
    assert params(scenario="press", set="hand=three_finger").n_fingers == 3
    one = tmp_path / "one.toml"
    one.write_text("[[fingers]]\nlink1_m = 0.05\n")
    assert params(scenario="press3", params=str(one)).n_fingers == 1  # --params wins
    scenario = sc.load_scenario("hold_ball3")
    assert hand_params(resolve("physics", env={}), scenario).n_fingers == 3
    with pytest.raises(ConfigError, match="hand parameters nope: unknown hand 'nope'"):
        params(scenario="press", set="hand=nope")
