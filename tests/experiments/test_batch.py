"""`qddhand batch` as a study: the same trials on every backend, streamed JSON Lines results
that a SIGINT, a killed worker or a rerun with --resume never lose or repeat, grids, the
report. The stack tests run a short smack-and-snatch (1 s instead of 2 s, judged from 0.8 s)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from helpers import REPO, cmdline, processes_with_env, qddhand, wait_for

from qddhand.batch import progress_text
from qddhand.batch_backends import RUN_FIELDS
from qddhand.batch_plan import Study, parse_grid, progress_figures, split_values, tally
from qddhand.batch_report import cell_table, plot_cells
from qddhand.batch_results import ResultsFile, read_results
from qddhand.cli import main
from qddhand.launcher import free_port
from qddhand.services.errors import ConfigError

SHORT = ("--set", "duration_s=1.0", "--set", "success.t_ref_s=0.8", "--quiet")
#: 2 grid cells x 2 trials (each backend runs them all; two per worker at --jobs 2)
FOUR = ("--trials", "2", "--seed", "5", "--grid", "world.wrist.dip.speed_m_s=0.6,0.95")


@pytest.fixture
def tag():
    """QDD_BATCH_TEST=tag in the environment of everything a test starts; afterwards no
    process with it may remain (services stop within a moment of losing their parent)."""
    t = uuid.uuid4().hex[:10]
    yield t
    with contextlib.suppress(AssertionError):
        wait_for(lambda: not processes_with_env("QDD_BATCH_TEST", t), 10, "no process left")
    left = processes_with_env("QDD_BATCH_TEST", t)
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"processes left behind: {[cmdline(p) for p in left]}"


def batch(tag: str, *args: str, timeout_s: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "qddhand", "batch", "smack_snatch", *args],
        cwd=REPO,
        env={**os.environ, "QDD_BATCH_TEST": tag},
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def trials_of(path: Path) -> list[dict]:
    """The trial lines of a results file, in file order."""
    return [json.loads(line) for line in path.read_text().splitlines()[1:]]


# ------------------------------------------------------------------ multi-process


@pytest.mark.stack
def test_the_same_trials_with_one_or_two_jobs_and_on_a_dask_cluster(tag, tmp_path):
    backends = {
        "jobs1": ("--jobs", "1"),
        "jobs2": ("--jobs", "2"),
        "dask": ("--backend", "dask", "--jobs", "2"),  # a LocalCluster of 2 worker processes
    }
    rows = {}
    for name, args in backends.items():
        out = tmp_path / f"{name}.jsonl"
        r = batch(tag, *FOUR, *SHORT, *args, "--out", str(out), "--log-dir", str(tmp_path))
        assert r.returncode in (0, 1), r.stdout + r.stderr
        head, rows[name] = read_results(out)
        assert head["progress"]["state"] == "done"
        assert head["progress"]["done"] == 4
        assert sum(head["progress"]["workers"].values()) == 4
        assert len(head["progress"]["workers"]) == (1 if name == "jobs1" else 2)
    workers = {r["worker"] for r in rows["dask"]}
    assert all(w.startswith("tcp://127.0.0.1:") for w in workers)
    assert any(r["metrics"] for r in rows["jobs1"])  # something to compare
    ref = sorted(rows["jobs1"], key=lambda r: r["trial"])
    assert [r["trial"] for r in ref] == list(range(4))
    for name in ("jobs2", "dask"):
        other = sorted(rows[name], key=lambda r: r["trial"])
        assert len(other) == 4
        for a, b in zip(ref, other, strict=True):
            assert a.keys() == b.keys()
            for field in a.keys() - set(RUN_FIELDS):
                assert a[field] == b[field], (name, a["trial"], field)


@pytest.mark.stack
def test_resume_after_sigint_loses_no_trial_and_runs_none_twice(tag, tmp_path):
    out = tmp_path / "study.jsonl"
    args = ("--trials", "6", *SHORT, "--out", str(out), "--log-dir", str(tmp_path))
    p = qddhand("batch", "smack_snatch", *args, "--jobs", "2", env={"QDD_BATCH_TEST": tag})
    try:
        wait_for(lambda: out.exists() and len(trials_of(out)) >= 2, 120, "two recorded trials")
        p.send_signal(signal.SIGINT)
        said, _ = p.communicate(timeout=60)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 130, said
    assert "interrupted" in said and "--resume" in said
    head, before = read_results(out)
    assert head["progress"]["state"] == "interrupted"
    assert 2 <= len(before) < 6
    assert all(r["status"] != "error" for r in before)  # the stopped trials are not recorded

    r = batch(tag, *args, "--resume", "--jobs", "1")
    assert r.returncode in (0, 1), r.stdout + r.stderr
    after = trials_of(out)
    assert sorted(t["trial"] for t in after) == list(range(6))  # each trial once
    assert after[: len(before)] == before  # what was recorded stays as it was
    assert all(t["status"] != "error" for t in after)
    assert read_results(out)[0]["progress"]["state"] == "done"
    assert "6 trials" in r.stdout

    r = batch(tag, *args, "--resume")  # nothing left to run
    assert r.returncode in (0, 1), r.stdout + r.stderr
    assert len(trials_of(out)) == 6


def _children(pid: int, needle: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        with contextlib.suppress(OSError, IndexError, ValueError):
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid and needle in cmdline(int(d.name)):
                out.append(int(d.name))
    return out


@pytest.mark.stack
def test_a_killed_worker_retries_its_trial_once_then_records_an_error(tag, tmp_path):
    from distributed import Client

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "QDD_BATCH_TEST": tag}
    dask = [str(Path(sys.executable).with_name("dask"))]
    log = open(tmp_path / "cluster.log", "wb")  # noqa: SIM115 (closed below)
    cluster = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        ),
        subprocess.Popen(
            [*dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--host",
             "127.0.0.1", "--no-dashboard"],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            cwd=tmp_path,
        ),
    ]  # fmt: skip
    out = tmp_path / "study.jsonl"
    study = client = None
    try:
        client = wait_for(lambda: _connect(Client, address), 60, "the Dask scheduler")
        client.wait_for_workers(1, timeout=60)
        study = qddhand(
            "batch", "smack_snatch", "--trials", "3", *SHORT, "--out", str(out),
            "--log-dir", str(tmp_path / "logs"), "--backend", "dask", "--scheduler", address,
            env={"QDD_BATCH_TEST": tag},
        )  # fmt: skip

        def kill_the_worker_of(trial: int) -> str:
            """SIGKILL the worker once its stack for ``trial`` runs; its address."""

            def running():
                for addr, keys in client.processing().items():
                    if any(k.endswith(f"-{trial}") for k in keys):
                        try:
                            pid = client.run(os.getpid, workers=[addr])[addr]
                        except OSError:  # the worker just died (CommClosedError)
                            return None
                        return (addr, pid) if _children(pid, "physics") else None
                return None

            addr, pid = wait_for(running, 60, f"trial {trial} running", interval_s=0.2)
            os.kill(pid, signal.SIGKILL)
            return addr

        first = kill_the_worker_of(0)
        second = kill_the_worker_of(0)  # on the worker restarted by its nanny
        assert second != first
        third = kill_the_worker_of(1)  # once only: the retry runs it
        said, _ = study.communicate(timeout=120)
    finally:
        if client is not None:
            client.close()
        if study is not None:
            study.kill()
            study.wait()
        for p in cluster:
            p.terminate()
        for p in cluster:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        log.close()
    assert study.returncode == 2, said  # an error among the trials
    rows = {r["trial"]: r for r in trials_of(out)}
    assert sorted(rows) == [0, 1, 2] and len(trials_of(out)) == 3
    assert rows[0]["status"] == "error" and "worker died twice" in rows[0]["reason"]
    assert rows[0]["worker"] == second
    assert rows[1]["status"] in ("pass", "fail") and rows[1]["worker"] != third
    assert rows[2]["status"] in ("pass", "fail")
    assert "1 error" in said


def _connect(client_cls, address):
    try:
        return client_cls(address, timeout=2)
    except OSError:
        return None


# ------------------------------------------------------------------ bad input, in-process


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--grid", "world.wrist.dipx.speed_m_s=0.2,0.4"], "dipx is not a known key"),
        (["--grid", "task.k_n_m=[100,100],abc"], "--grid task.k_n_m=abc"),
        (["--grid", "world.objects.ball.radius_m=0.02,-0.01"], "radius_m=-0.01"),
        (["--grid", "task.k_n_m"], "expected KEY=V1,V2"),
        (["--grid", "task.k_n_m=[1,1],"], "no empty value"),
        (["--grid", "duration_s=1,2", "--grid", "duration_s=3"], "given twice"),
        (["--grid", "duration_s=1,1"], "a value is given twice"),
        (["--grid", "duration_s=1,2", "--set", "duration_s=3"], "also given with --set"),
        (["--trials", "0"], "--trials must be >= 1"),
        (["--jobs", "0"], "--jobs must be >= 1"),
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --backend dask"),
        (["--backend", "dask", "--scheduler", "tcp://127.0.0.1:1", "--jobs", "2"], "--jobs"),
    ],
)
def test_bad_options_give_one_error_line_before_anything_starts(argv, match, tmp_path, capsys):
    out = tmp_path / "r.jsonl"
    code = main(["batch", "smack_snatch", *argv, "--out", str(out), "--log-dir", str(tmp_path)])
    cap = capsys.readouterr()
    assert code == 2
    assert cap.err.startswith("error: ") and cap.err.count("\n") == 1 and match in cap.err, cap.err
    assert cap.out == ""
    assert list(tmp_path.iterdir()) == []  # no results file, no log directory


def test_resume_refuses_another_study_and_an_existing_file_without_it(tmp_path, capsys):
    out = tmp_path / "r.jsonl"
    common = ["batch", "smack_snatch", "--trials", "3", "--out", str(out), "--quiet"]
    from qddhand.batch import plan_study

    study, _ = plan_study("smack_snatch", 3, 0, (), ())
    ResultsFile.open(out, study.definition(), resume=False)[0].close()
    for argv, match in [
        ([*common, "--seed", "1", "--resume"], "differs in seed"),
        ([*common, "--grid", "duration_s=1,2", "--resume"], "differs in grid"),
        ([*common, "--set", "duration_s=1", "--resume"], "differs in sets"),
        (common, "exists: --resume"),
    ]:
        assert main(argv) == 2
        cap = capsys.readouterr()
        assert cap.err.startswith("error: ") and cap.err.count("\n") == 1, cap.err
        assert match in cap.err, cap.err
        assert not cap.out  # refused before it starts


# ------------------------------------------------------------------ pure


def test_grid_values_split_outside_brackets_and_quotes():
    assert split_values('0.2, [1,2],"a,b" ,x') == ["0.2", "[1,2]", '"a,b"', "x"]
    assert parse_grid(["a=1,2", "b=[1,1],[2,2]"]) == (("a", ("1", "2")), ("b", ("[1,1]", "[2,2]")))
    with pytest.raises(ConfigError, match="expected KEY"):
        parse_grid(["=1,2"])


def test_a_trial_depends_on_the_seed_and_its_index_only():
    ranges = {"world.wrist.dip.speed_m_s": [0.2, 1.0], "world.objects.ball.radius_m": [0.02, 0.03]}
    grid = (("task.k_n_m", ("[100,100]", "[200,200]")), ("world.wrist.dip.speed_m_s", ("0.5",)))
    s = Study("x", "h", 7, 3, grid, (), ranges)
    assert s.total == 6
    trials = [s.trial(i) for i in range(6)]
    assert [t.rep for t in trials] == [0, 1, 2, 0, 1, 2]
    assert [t.cell["task.k_n_m"] for t in trials] == ["[100,100]"] * 3 + ["[200,200]"] * 3
    # the grid's value wins over the draw; the cells see the same draws of the other keys
    assert all("world.wrist.dip.speed_m_s=0.5" in t.overrides for t in trials)
    radius = [next(o for o in t.overrides if "radius" in o) for t in trials]
    assert radius[:3] == radius[3:] and len(set(radius[:3])) == 3
    again = Study.from_definition(json.loads(json.dumps(s.definition())))
    assert [again.trial(i) for i in reversed(range(6))] == trials[::-1]
    assert Study("x", "h", 8, 3, grid, (), ranges).trial(0) != trials[0]


def _row(i, status, worker="w0", **metrics):
    return {"trial": i, "status": status, "cause": "" if status == "pass" else status,
            "worker": worker, "metrics": metrics}  # fmt: skip


def test_tally_counts_errors_apart_from_the_success_rate():
    rows = [_row(0, "pass"), _row(1, "pass"), _row(2, "fail"), _row(3, "error")]
    t = tally(rows)
    assert (t["pass"], t["fail"], t["error"], t["trials"]) == (2, 1, 1, 4)
    assert t["success_rate"] == pytest.approx(2 / 3)
    assert t["causes"] == {"fail": 1, "error": 1}
    f = progress_figures(rows, 10, rows[2:], 60.0)
    assert f["done"] == 4 and f["trials_per_min"] == 2.0 and f["eta_s"] == 180
    assert f["workers"] == {"w0": 2}
    line = progress_text(f)
    assert "4/10" in line and "(67 % so far)" in line and "ETA 3 min" in line, line
    assert line.endswith("by worker: w0 2")


def test_results_file_keeps_whole_lines_and_rewrites_its_header_in_place(tmp_path):
    path = tmp_path / "r.jsonl"
    d = {"scenario": "x", "seed": 1}
    f, rows = ResultsFile.open(path, d, resume=False)
    assert rows == []
    with pytest.raises(ConfigError, match="in use"):
        ResultsFile.open(path, d, resume=True)
    f.append({"trial": 0})
    f.append({"trial": 1})
    width = len(path.read_text().split("\n", 1)[0])
    f.set_progress({"done": 2})
    assert len(path.read_text().split("\n", 1)[0]) == width
    f.set_progress({"workers": {f"w{i}": i for i in range(1000)}})  # outgrows the header
    assert read_results(path)[0]["progress"]["workers"]["w999"] == 999
    assert [r["trial"] for r in read_results(path)[1]] == [0, 1]
    f.close()
    with path.open("a") as fh:
        fh.write('{"trial": 2, "sta')  # a crash in the middle of a line
    f, rows = ResultsFile.open(path, d, resume=True)
    assert [r["trial"] for r in rows] == [0, 1]
    f.append({"trial": 2})
    f.close()
    assert [r["trial"] for r in trials_of(path)] == [0, 1, 2]
    with pytest.raises(ConfigError, match="differs in seed"):
        ResultsFile.open(path, {**d, "seed": 2}, resume=True)


def test_report_per_cell_table_and_plots(tmp_path, capsys):
    grid = (("k", ("1", "2")), ("v", ("a", "b", "c")))
    s = Study("x", "h", 0, 2, grid, (), {})
    rows = []
    for i in range(s.total):
        t = s.trial(i)
        st = ("pass", "fail", "error")[i % 3]
        rows.append({**_row(i, st, lift_mm=float(i)), "cell": t.cell})
    table = cell_table(s, rows)
    assert len(table.splitlines()) == 7 and "lift_mm (median)" in table
    assert plot_cells(s, rows, tmp_path / "heat.png", ["lift_mm"]).stat().st_size > 10_000
    one = Study("x", "h", 0, 2, grid[:1], (), {})
    assert plot_cells(one, rows[:4], tmp_path / "bars.png", ["lift_mm"]).stat().st_size > 10_000
    # the command, on a file
    path = tmp_path / "r.jsonl"
    f, _ = ResultsFile.open(path, s.definition(), resume=False)
    for r in rows[:9]:
        f.append(r)
    f.set_progress({"state": "interrupted", "eta_s": 60, "trials_per_min": 3.0})
    f.close()
    png = tmp_path / "report.png"
    assert main(["batch-report", str(path), "-o", str(png)]) == 0
    out = capsys.readouterr().out
    assert "9 of 12 trials recorded (state interrupted" in out
    assert "9 trials, 3 pass, 3 fail, 3 error" in out
    assert png.stat().st_size > 10_000
    assert main(["batch-report", str(path), "--metrics", "nope"]) == 2
    assert capsys.readouterr().err.startswith("error: --metrics nope")
