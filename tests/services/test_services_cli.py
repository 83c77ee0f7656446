"""qddhand.cli.main: --help everywhere, one-line errors for user mistakes, listing commands.

Only paths that finish before any service or Zenoh session starts are exercised here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from helpers import qddhand

from qddhand import cli


@pytest.fixture(autouse=True)
def _no_qdd_env(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for k in list(os.environ):
        if k.startswith("QDD_"):
            monkeypatch.delenv(k)


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as ei:
        cli.main([*argv, "--help"])
    assert ei.value.code == 0
    out, err = capsys.readouterr()
    assert err == ""
    return " ".join(out.split())  # argparse wraps lines


def test_top_level_help(capsys: pytest.CaptureFixture[str]) -> None:
    out = _help(capsys)
    assert "usage: qddhand" in out
    assert "quasi-direct-drive hand" in out
    for sub in ("run", "service", "scenarios", "params", "health"):
        assert sub in out


@pytest.mark.parametrize(
    ("sub", "mentions"),
    [
        ("run", ["run SCENARIO in lockstep", "verdict", "--set", "--clock", "--seed", "--view"]),
        ("service", ["Run one service", "QDD_", "--finger", "--config", "--hand-id"]),
        pytest.param(
            "scenarios",
            ["List the packaged scenarios"],
        ),
        pytest.param(
            "params",
            ["hand parameters", "derived"],
        ),
        ("health", ["liveliness token", "--timeout", "--hand-id", "--connect", "--profile"]),
        ("status", ["--once", "--profile", "--certs", "--identity"]),
        ("control", ["stop", "set-task", "set-gains", "control queryable"]),
        ("certs", ["init", "check", "mutual TLS"]),
        ("view", ["Foxglove", "ws://HOST:PORT", "--port", "--max-hz", "--wait-s", "--scenario"]),
    ],
)
def test_subcommand_help(capsys: pytest.CaptureFixture[str], sub: str, mentions: list) -> None:
    out = _help(capsys, sub)
    assert f"usage: qddhand {sub}" in out
    for text in mentions:
        assert text in out, text


def test_service_help_lists_every_service(capsys: pytest.CaptureFixture[str]) -> None:
    out = _help(capsys, "service")
    for name in cli.SERVICES:
        assert name in out


def _user_error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code = cli.main(list(argv))
    _, err = capsys.readouterr()
    assert code != 0
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]


def test_run_unknown_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "run", "nosuchscenario")
    assert "nosuchscenario" in line
    assert "press" in line
    assert "hold" in line


@pytest.mark.parametrize(
    ("argv", "mentions"),
    [
        (("--port", "70000"), ["flag --port", "65535"]),
        (("--max-hz", "-1"), ["flag --max-hz", ">= 0"]),
        (("--wait-s", "soon"), ["flag --wait-s"]),
        (("--scenario", "nosuchscenario"), ["nosuchscenario", "press"]),
    ],
)
def test_view_bad_options(capsys: pytest.CaptureFixture[str], argv, mentions) -> None:
    """Refused before any connection is tried (no router needed to hear it)."""
    line = _user_error(capsys, "view", *argv)
    for text in mentions:
        assert text in line, line


def test_run_bad_view_port(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "run", "press", "--view", "--view-port", "70000")
    assert "--view-port 70000" in line


@pytest.mark.parametrize("value", ["0", "-3", "nan"])
def test_run_bad_recorder_timeout(capsys: pytest.CaptureFixture[str], value) -> None:
    line = _user_error(capsys, "run", "press", "--recorder-timeout-s", value)
    assert "--recorder-timeout-s must be > 0 s" in line


def test_run_bad_set(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "run", "press", "--set", "badformat")
    assert "badformat" in line
    assert "KEY=VALUE" in line


def test_run_bad_override_value(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "run", "press", "--set", "duration_s=-1")
    assert "duration_s" in line
    line = _user_error(capsys, "run", "press", "--set", "colour=red")
    assert "colour" in line


def test_run_missing_scenario_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = _user_error(capsys, "run", str(tmp_path / "x.toml"))
    assert "does not exist" in line


def test_params_missing_file(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "params", "/nonexistent.toml")
    assert "/nonexistent.toml" in line


def test_params_invalid_toml(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    p = tmp_path / "hand.toml"
    p.write_text("this = = not toml")
    line = _user_error(capsys, "params", str(p))
    assert str(p) in line


def test_params_default(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["params"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    d = json.loads(out)
    assert set(d["derived"]) == {"kt_nm_per_a", "torque_limit_nm", "max_voltage_v"}


def test_params_packaged_hand(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["params", "three_finger"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [round(math.degrees(f["yaw_rad"])) for f in d["fingers"]] == [0, 120, 240]
    assert "unknown hand 'five_finger' (packaged: four_finger, three_finger" in _user_error(
        capsys, "params", "five_finger"
    )


def test_service_foc_without_finger(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "service", "foc")
    assert "--finger" in line


def test_service_foc_bad_finger(capsys: pytest.CaptureFixture[str]) -> None:
    assert "--finger" in _user_error(capsys, "service", "foc", "--finger", "9")


def test_service_bad_clock(capsys: pytest.CaptureFixture[str]) -> None:
    line = _user_error(capsys, "service", "physics", "--clock", "warp")
    assert "clock" in line
    assert "lockstep" in line
    assert "flag --clock" in line


def test_service_bad_env(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("QDD_HAND_ID", "a/b")
    line = _user_error(capsys, "service", "coordinator")
    assert "QDD_HAND_ID" in line


def test_service_missing_config(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = str(tmp_path / "nope.toml")
    assert path in _user_error(capsys, "service", "physics", "--config", path)


def test_health_bad_hand_id(capsys: pytest.CaptureFixture[str]) -> None:
    assert "hand_id" in _user_error(capsys, "health", "physics", "--hand-id", "*")


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["nosuchcommand"],
        ["service", "nosuchservice"],
        ["run"],
        ["run", "press", "--clock", "x"],
    ],
    ids=["none", "bad-command", "bad-service", "run-no-scenario", "run-bad-clock"],
)
def test_argparse_mistakes_exit_2(capsys: pytest.CaptureFixture[str], argv: list) -> None:
    with pytest.raises(SystemExit) as ei:
        cli.main(argv)
    assert ei.value.code == 2
    _, err = capsys.readouterr()
    assert "error:" in err
    assert "Traceback" not in err


def test_scenarios_lists_press_and_hold(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["scenarios"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    names = {line.split()[0] for line in out.splitlines() if line.strip()}
    assert {"press", "hold"} <= names
    for line in out.splitlines():
        assert len(line.split(maxsplit=1)) == 2  # name and description


def test_status_without_a_stack_says_so(port: int) -> None:
    # a 2 s connect timeout instead of the 10 s default: the same error, sooner
    p = qddhand(
        "status", "--once", "--connect", f"tcp/127.0.0.1:{port}",
        env={"QDD_CONNECT_TIMEOUT_S": "2"},
    )  # fmt: skip
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 2
    assert out.startswith("error: cannot reach a Zenoh router at") and "Traceback" not in out
