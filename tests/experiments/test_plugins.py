"""Plug-ins by entry points (scenarios/plugins.py): tasks, judges and scenarios that an
installed package adds, and the one error line when one is missing, clashes or is broken.

The unit tests fake the installed distributions (a dist-info and modules in tmp_path, and
``importlib.metadata.entry_points`` answering from them only); the stack test installs
``examples/wave_task`` into a directory of its own (never the shared venv) and runs its
scenario with that directory on PYTHONPATH, then without it.
"""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import REPO, processes_with_env, qddhand_done

from qddhand.cli import main
from qddhand.hand_model.errors import TableError
from qddhand.hand_model.params import DEFAULT_PARAMS
from qddhand.scenario_check import check_scenario
from qddhand.scenarios import plugins
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.loader import list_scenarios, load_scenario
from qddhand.services.coordinator.tasks import make_task
from qddhand.services.coordinator.tasks.hold import HoldTask
from qddhand.services.errors import ConfigError
from qddhand.services.physics.judges import make_judge

SCENARIO = """\
name = "{name}"
description = "a plug-in's scenario"
duration_s = 0.5
[task]
kind = "{task}"
[success]
kind = "{judge}"
targets_m = [[-0.0104, -0.0989], [0.0104, -0.0989]]
"""

MODULE = """\
from qddhand.services.coordinator.tasks.hold import HoldTask
from qddhand.services.physics.judges.track import TrackJudge


class FakeTask(HoldTask):
    name = "fake_task"


class FakeJudge(TrackJudge):
    name = "fake_judge"


class NotATask:
    pass
"""


@pytest.fixture
def install(tmp_path, monkeypatch):
    """``install(dist, entry_points, files)``: a fake installed distribution ``dist`` with
    ``entry_points`` ({group: {name: value}}) and ``files`` ({path: text}) importable; the
    entry points of these fakes are then the only ones installed."""
    root = tmp_path / "site"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    dists: list[importlib.metadata.Distribution] = []
    before = set(sys.modules)

    def entry_points(group=None, **_):
        return [ep for d in dists for ep in d.entry_points if ep.group == group]

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    plugins.clear_cache()

    def add(dist: str, eps: dict[str, dict[str, str]], files: dict[str, str]) -> None:
        for rel, text in files.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_text(text)
        info = root / f"{dist.replace('-', '_')}-1.2.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.2\n")
        (info / "entry_points.txt").write_text(
            "".join(
                f"[{g}]\n" + "".join(f"{n} = {v}\n" for n, v in m.items()) for g, m in eps.items()
            )
        )
        dists.append(importlib.metadata.PathDistribution(info))
        plugins.clear_cache()

    yield add
    plugins.clear_cache()
    for name in set(sys.modules) - before:
        if name.startswith("fakeplug"):
            del sys.modules[name]


def fake_plugin(install, scenario: dict[str, str] | None = None, **more_eps) -> None:
    """fake-plugin 1.2: task fake_task, judge fake_judge and scenario fake_scn."""
    files = {
        "fakeplug/__init__.py": "",
        "fakeplug/mod.py": MODULE,
        "fakeplug/scn/__init__.py": "",
        "fakeplug/scn/fake_scn.toml": SCENARIO.format(
            name="fake_scn", task="fake_task", judge="fake_judge"
        ),
    }
    eps = {
        plugins.TASKS_GROUP: {"fake_task": "fakeplug.mod:FakeTask"},
        plugins.JUDGES_GROUP: {"fake_judge": "fakeplug.mod:FakeJudge"},
        plugins.SCENARIOS_GROUP: {"fakeplug": "fakeplug.scn"},
    }
    for group, extra in more_eps.items():
        eps[f"qddhand.{group}"].update(extra)
    install("fake-plugin", eps, {**files, **(scenario or {})})


# ------------------------------------------------------------------ found and built


def test_a_plugins_task_judge_and_scenario_are_found(install) -> None:
    fake_plugin(install)
    task = make_task({"kind": "fake_task"}, 2)
    assert type(task).__name__ == "FakeTask" and isinstance(task, HoldTask)
    spec = {"kind": "fake_judge", "targets_m": [[0.0, -0.1], [0.0, -0.1]]}
    assert type(make_judge(spec, 0.001)).__name__ == "FakeJudge"
    rows = dict(list_scenarios())
    assert rows["fake_scn"] == "a plug-in's scenario [plug-in fake-plugin 1.2]"
    assert "press" in rows  # the built-ins are still listed
    sc = check_scenario("fake_scn", {}, DEFAULT_PARAMS)
    assert sc.name == "fake_scn" and sc.task["kind"] == "fake_task"
    assert Path(sc.source).parent.name == "scn"
    assert load_scenario("press").name == "press"


# ------------------------------------------------------------------ missing


def test_a_missing_task_names_its_group_and_suggests_pip(install, tmp_path) -> None:
    fake_plugin(install)
    path = tmp_path / "needs.toml"
    path.write_text(SCENARIO.format(name="needs", task="wave", judge="fake_judge"))
    with pytest.raises(ScenarioError) as e:
        check_scenario(str(path), {}, DEFAULT_PARAMS)
    msg = str(e.value)
    assert msg.startswith("scenario needs: task.kind must be one of hold, press"), msg
    assert "fake_task (got 'wave')" in msg  # the plug-ins' kinds are known ones too
    assert "no installed package provides entry point 'wave' in group 'qddhand.tasks'" in msg
    assert "pip install" in msg
    with pytest.raises(TableError, match=r"'wave' in group 'qddhand\.tasks'"):  # a bad value
        make_task({"kind": "wave"}, 2)


def test_a_missing_judge_names_its_group(install, tmp_path) -> None:
    fake_plugin(install)
    path = tmp_path / "needs.toml"
    path.write_text(SCENARIO.format(name="needs", task="fake_task", judge="wave_tracked"))
    with pytest.raises(ScenarioError) as e:
        check_scenario(str(path), {}, DEFAULT_PARAMS)
    assert "entry point 'wave_tracked' in group 'qddhand.judges' (pip install" in str(e.value)
    with pytest.raises(ConfigError, match=r"'wave_tracked' in group 'qddhand\.judges'"):
        make_judge({"kind": "wave_tracked"}, 0.001)


def test_an_unknown_scenario_names_the_scenarios_group(install) -> None:
    fake_plugin(install)
    with pytest.raises(ScenarioError) as e:
        load_scenario("wave")
    msg = str(e.value)
    assert msg.startswith("unknown scenario 'wave' (known: coin_pick, fake_scn, "), msg
    assert "entry point group 'qddhand.scenarios' (pip install" in msg


def test_qddhand_run_prints_one_error_line_and_exits_2(install, tmp_path, capsys) -> None:
    path = tmp_path / "needs.toml"
    path.write_text(SCENARIO.format(name="needs", task="wave", judge="track"))
    logs = tmp_path / "logs"
    assert main(["run", str(path), "--log-dir", str(logs), "--no-record"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("error: scenario needs: task.kind"), err
    assert "'wave' in group 'qddhand.tasks' (pip install" in err
    assert not logs.exists()  # nothing started


# ------------------------------------------------------------------ clashes


def test_a_plugin_kind_that_is_a_builtin_is_an_error_naming_both(install) -> None:
    fake_plugin(install, tasks={"hold": "fakeplug.mod:FakeTask"})
    with pytest.raises(plugins.PluginError) as e:
        make_task({"kind": "hold"}, 2)
    assert str(e.value) == (
        "task 'hold' is defined twice: built into qddhand and by plug-in fake-plugin 1.2"
        " (entry point 'hold' = 'fakeplug.mod:FakeTask' in group 'qddhand.tasks');"
        " uninstall the plug-in or rename its entry point"
    )
    assert make_task({"kind": "press", "x_d_m": [0.0, -0.1]}, 2).name == "press"


def test_two_plugins_with_one_name_is_an_error_naming_both(install) -> None:
    fake_plugin(install)
    install("other-plugin", {plugins.JUDGES_GROUP: {"fake_judge": "fakeplug.mod:FakeJudge"}}, {})
    with pytest.raises(ScenarioError) as e:
        check_scenario("fake_scn", {}, DEFAULT_PARAMS)
    msg = str(e.value)
    assert "judge 'fake_judge' is defined twice: by plug-in fake-plugin 1.2" in msg
    assert "and by plug-in other-plugin 1.2" in msg


def test_a_plugin_scenario_named_like_a_builtin_is_an_error(install) -> None:
    press = SCENARIO.format(name="press", task="fake_task", judge="fake_judge")
    fake_plugin(install, {"fakeplug/scn/press.toml": press})
    for f in (list_scenarios, lambda: load_scenario("press")):
        with pytest.raises(plugins.PluginError, match="scenario 'press' is defined twice: built"):
            f()
    assert load_scenario("hold").name == "hold"  # only that name is ambiguous


# ------------------------------------------------------------------ broken


def test_a_plugin_that_fails_to_import_names_its_distribution(install) -> None:
    install(
        "broken-plugin",
        {plugins.TASKS_GROUP: {"bad": "fakeplug_broken:Task"}},
        {"fakeplug_broken.py": "raise RuntimeError('boom')\n"},
    )
    with pytest.raises(plugins.PluginError) as e:
        make_task({"kind": "bad"}, 2)
    assert str(e.value) == (
        "plug-in broken-plugin 1.2 (entry point 'bad' = 'fakeplug_broken:Task' in group"
        " 'qddhand.tasks') failed to load: RuntimeError: boom"
    )
    assert isinstance(e.value, ValueError)  # a live set-task request rejects it
    assert make_task({"kind": "hold"}, 2).name == "hold"  # the others are not affected


def test_a_broken_scenario_collection_fails_only_what_it_may_provide(install) -> None:
    install(
        "broken-plugin",
        {plugins.SCENARIOS_GROUP: {"broken": "fakeplug_missing.scenarios"}},
        {},
    )
    assert load_scenario("press").name == "press"
    for f in (list_scenarios, lambda: load_scenario("wave")):
        with pytest.raises(plugins.PluginError) as e:
            f()
        assert str(e.value).startswith("plug-in broken-plugin 1.2 (entry point 'broken'")
        assert "ModuleNotFoundError: No module named 'fakeplug_missing'" in str(e.value)


def test_an_entry_point_of_the_wrong_kind_is_named(install) -> None:
    fake_plugin(
        install,
        tasks={"not_a_task": "fakeplug.mod:NotATask"},
        scenarios={"not_a_package": "fakeplug.mod:FakeTask"},
    )
    with pytest.raises(plugins.PluginError, match=r"NotATask is not a Task \(qddhand\.services"):
        make_task({"kind": "not_a_task"}, 2)
    with pytest.raises(plugins.PluginError, match=r"'not_a_package'.* must name a package"):
        list_scenarios()


# ------------------------------------------------------------------ the example, installed


def _install_example(target: Path, tmp_path: Path) -> None:
    """pip install examples/wave_task into ``target`` (a copy of it is built, so the work
    tree gets no build/ or egg-info); without build isolation when the venv's setuptools
    can build a wheel by itself."""
    src = tmp_path / "wave_task"
    shutil.copytree(REPO / "examples" / "wave_task", src)
    import setuptools

    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    try:
        import wheel  # noqa: F401

        isolated = False
    except ImportError:
        isolated = (major, minor) < (70, 1)  # bdist_wheel moved into setuptools in 70.1
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target)]
    cmd += [] if isolated else ["--no-build-isolation"]
    r = subprocess.run([*cmd, str(src)], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stdout + r.stderr


def _qddhand(*args: str, pythonpath: str = "") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    return qddhand_done(*args, env=env, timeout_s=240)


@pytest.mark.stack
def test_the_wave_example_runs_installed_and_is_one_error_uninstalled(
    hand_id, port, tmp_path
) -> None:
    target = tmp_path / "site"
    _install_example(target, tmp_path)
    assert (target / "qddhand_wave" / "scenarios" / "wave.toml").is_file()

    listed = _qddhand("scenarios", pythonpath=str(target))
    assert listed.returncode == 0, listed.stderr
    rows = [line for line in listed.stdout.splitlines() if line.split()[:1] == ["wave"]]
    assert len(rows) == 1 and rows[0].endswith("[plug-in qddhand-wave 0.1.0]"), listed.stdout

    rec = tmp_path / "wave.mcap"
    stack = ("--hand-id", hand_id, "--port", str(port), "--log-dir", str(tmp_path / "logs"))
    r = _qddhand("run", "wave", *stack, "--record-path", str(rec), pythonpath=str(target))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "verdict: PASS - worst fingertip error" in r.stdout, r.stdout
    assert rec.is_file()

    # uninstalled: by name, and by the file (its task and judge are then nowhere)
    scenario_file = target / "qddhand_wave" / "scenarios" / "wave.toml"
    logs = tmp_path / "logs-uninstalled"
    stack = ("--hand-id", hand_id, "--port", str(port), "--log-dir", str(logs))
    for scenario, group in (("wave", "qddhand.scenarios"), (str(scenario_file), "qddhand.tasks")):
        r = _qddhand("run", scenario, *stack, "--no-record")
        assert r.returncode == 2, r.stdout + r.stderr
        assert r.stdout == ""
        lines = r.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
        assert f"group {group!r}" in lines[0] and "pip install" in lines[0], lines[0]
        assert processes_with_env("QDD_HAND_ID", hand_id) == []
        assert not logs.exists()
