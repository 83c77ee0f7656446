"""``qddhand batch NAME``: a scenario's success rate over randomised trials and parameter grids.

The scenario's ``[random]`` table declares uniform ranges for dotted scenario keys::

    [random]
    "world.objects.ball.radius_m" = [0.020, 0.035]                  # scalar: [lo, hi]
    "world.objects.table.position_m" = [[0, 0, -0.03], [0, 0, 0.03]]  # array: [lo, hi]

``--grid KEY=V1,V2,...`` (repeatable) sweeps keys over the cross product of their values,
``--trials`` trials per grid cell (batch_plan.py: which values a trial gets, the same
whatever runs it). Every trial runs the whole stack on its own free port and log directory,
in threads of this process (``--backend local --jobs J``) or on a Dask cluster
(``--backend dask``: a local cluster of J worker processes, or ``--scheduler ADDRESS``'s
workers). Results stream to a JSON Lines file as trials finish (batch_results.py);
``--resume`` goes on with a stopped study. Prints progress, then the success rate with its
95 % Wilson interval, pass / fail / error counts and the failure causes (per grid cell with
a grid); ``qddhand batch-report FILE`` tells the same from the file and plots it.
"""

from __future__ import annotations

import argparse
import hashlib
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from qddhand.batch_backends import DaskBackend, LocalBackend, SchedulerLost, TrialSpec
from qddhand.batch_plan import Study, parse_grid, progress_figures, sample_overrides, tally
from qddhand.batch_report import add_command as add_report_command
from qddhand.batch_report import cell_table, duration_text, summary_table
from qddhand.batch_results import ResultsFile
from qddhand.recorder import progress as prog
from qddhand.scenarios.errors import ScenarioError
from qddhand.services.errors import ConfigError, ServiceError

#: without a terminal, a progress line at most this often
LINE_PERIOD_S = 30.0
#: the progress line names the workers up to this many (the results file names them all)
MAX_WORKERS_SHOWN = 4


def plan_study(
    scenario: str, trials: int, seed: int, sets: Sequence[str], grid: Sequence[str]
) -> tuple[Study, str]:
    """The study and its scenario file's text, once every grid cell's scenario builds:
    ConfigError / ScenarioError otherwise, before anything starts."""
    from qddhand.scenario_check import check_scenario
    from qddhand.scenarios.loader import load_scenario
    from qddhand.services.shell.config import resolve
    from qddhand.services.shell.params import hand_params

    bad = [s for s in sets if "=" not in s]
    if bad:
        raise ConfigError(f"--set {bad[0]!r}: expected KEY=VALUE")
    if trials < 1:
        raise ConfigError("--trials must be >= 1")
    base = dict(s.split("=", 1) for s in sets)
    # what the services will load: --params, else the scenario's hand
    params = hand_params(resolve("operator"), load_scenario(scenario, base))
    sc = check_scenario(scenario, base, params)
    ranges = sc.raw.get("random", {})
    if not isinstance(ranges, dict):
        raise ConfigError(f"scenario {sc.name}: [random] must be a table")
    axes = parse_grid(grid, sets)
    first = dict(s.split("=", 1) for s in sample_overrides(ranges, seed, 0))
    for key, values in axes:
        for v in values:
            try:
                check_scenario(scenario, {**first, key: v, **base}, params)
            except ScenarioError as e:
                raise ConfigError(f"--grid {key}={v}: {e}") from None
    text = Path(sc.source).read_text()
    study = Study(
        sc.name, hashlib.sha256(text.encode()).hexdigest(), seed, trials, axes, tuple(sets), ranges
    )
    for cell in study.cells[1:] if len(axes) > 1 else ():  # combinations of valid values
        try:
            check_scenario(scenario, {**first, **cell, **base}, params)
        except ScenarioError as e:
            raise ConfigError(f"--grid cell {cell}: {e}") from None
    return study, text


def default_out(study: Study) -> Path:
    """batch/NAME_seedS_nN.jsonl (with ``_grid-HASH`` for a grid)."""
    grid = ""
    if study.grid:
        grid = "_grid-" + hashlib.sha256(repr(study.grid).encode()).hexdigest()[:6]
    return Path(f"batch/{study.scenario}_seed{study.seed}_n{study.trials}{grid}.jsonl")


def run_study(
    study: Study,
    text: str,
    *,
    out: str | Path,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    resume: bool = False,
    timeout_s: float = 20.0,
    log_root: str = "logs/batch",
    progress: Callable[[Mapping[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run (or with ``resume`` go on with) ``study``, its scenario file being ``text``; its
    summary (batch_plan.tally, plus the study, the rows by trial and whether every trial is
    recorded). KeyboardInterrupt and a lost scheduler propagate once the file says so."""
    out = Path(out)
    new = not out.exists()
    results, rows = ResultsFile.open(out, study.definition(), resume)
    recorded = {r["trial"] for r in rows}
    logs = f"{log_root}/{out.stem}-{hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:6]}"
    name = re.sub(r"[^\w.-]", "_", study.scenario)
    specs = (
        TrialSpec(
            i,
            name,
            text,
            (*study.trial(i).overrides, *study.sets),
            study.seed,
            timeout_s,
            f"{logs}/trial{i:05d}",
        )
        for i in range(study.total)
        if i not in recorded
    )
    session: list[dict[str, Any]] = []
    t0 = time.monotonic()

    def figures(state: str) -> dict[str, Any]:
        fig = progress_figures(rows, study.total, session, time.monotonic() - t0)
        return {"state": state, **fig, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}

    try:
        dask = backend == "dask"
        engine = (
            DaskBackend(scheduler, jobs, Path(logs) / "dask.log") if dask else LocalBackend(jobs)
        )
    except BaseException:
        results.close(discard=new)
        raise
    state = "interrupted"
    try:
        fig = figures("running")
        results.set_progress(fig)
        if progress is not None:
            progress(fig)
        with engine:
            for spec, outcome in engine.run(specs):
                t = study.trial(spec.trial)
                row = {"trial": t.index, "cell": t.cell, "rep": t.rep, "overrides": t.overrides}
                row.update(outcome)
                results.append(row)
                rows.append(row)
                session.append(row)
                fig = figures("running")
                results.set_progress(fig)
                if progress is not None:
                    progress(fig)
        state = "done"
    except SchedulerLost as e:
        state = "lost scheduler"
        done = f"{len(rows)} of {study.total} trials are in {out}"
        raise ServiceError(f"{e}: {done} (run again with --resume to go on)") from None
    finally:
        results.set_progress(figures(state))
        results.close()
    rows.sort(key=lambda r: r["trial"])
    return {
        "scenario": study.scenario,
        "seed": study.seed,
        "study": study.definition(),
        **tally(rows),
        "complete": len(rows) == study.total,
        "results": rows,
        "out": str(out),
    }


def run_batch(
    scenario: str,
    trials: int,
    *,
    seed: int = 0,
    sets: Sequence[str] = (),
    grid: Sequence[str] = (),
    **run: Any,
) -> dict[str, Any]:
    """plan_study, then run_study (``run``: its options, ``out`` required)."""
    return run_study(*plan_study(scenario, trials, seed, sets, grid), **run)


class StudyProgress:
    """Progress of a study on ``stream``: what it runs and where its results go, then a
    ``\\r`` line on a terminal, else a line at most every LINE_PERIOD_S (and at the end)."""

    def __init__(self, study: Study, out: Path, stream: TextIO = sys.stderr) -> None:
        self.study, self.out = study, out
        self.started = False
        self.stream = stream
        self.tty = prog.wanted(None, stream)
        self.bar = prog.Progress(stream if self.tty else None, "batch")
        self.last_s = time.monotonic()
        self.pending = ""

    def __call__(self, fig: Mapping[str, Any]) -> None:
        if not self.started:
            self.started = True
            st = self.study
            cells = f" ({len(st.cells)} grid cells x {st.trials})" if st.grid else ""
            again = f", {fig['done']} recorded before" if fig["done"] else ""
            print(
                f"study: {st.total} trials of {st.scenario}{cells}{again}, results in {self.out}",
                file=self.stream,
                flush=True,
            )
            return
        line = progress_text(fig)
        if self.tty:
            self.bar.update(fig["done"] / max(1, fig["total"]), line, force=True)
        elif time.monotonic() - self.last_s >= LINE_PERIOD_S or fig["done"] == fig["total"]:
            self.last_s = time.monotonic()
            self.pending = ""
            print(f"batch {line}", file=self.stream, flush=True)
        else:
            self.pending = line

    def end(self) -> None:
        self.bar.end()
        if self.pending:
            print(f"batch {self.pending}", file=self.stream, flush=True)
            self.pending = ""


def progress_text(fig: Mapping[str, Any]) -> str:
    """``37/100  pass 30 fail 5 error 2 (86 % so far)  12.3/min  ETA 5 min  by worker ...``"""
    rate = "" if fig["pass_rate"] is None else f" ({100 * fig['pass_rate']:.0f} % so far)"
    eta = f"  ETA {duration_text(fig['eta_s'])}" if fig["eta_s"] else ""
    per = fig["workers"]
    workers = ", ".join(f"{w.removeprefix('tcp://')} {n}" for w, n in per.items())
    if len(per) > MAX_WORKERS_SHOWN:
        workers = f"{len(per)} workers, {min(per.values())}-{max(per.values())} each"
    return (
        f"{fig['done']}/{fig['total']}  pass {fig['pass']} fail {fig['fail']} "
        f"error {fig['error']}{rate}  {fig['trials_per_min']:.1f}/min{eta}"
        + (f"  by worker: {workers}" if workers else "")
    )


def cmd_batch(a: argparse.Namespace) -> int:
    if a.scheduler and a.backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    if a.scheduler and a.jobs is not None:
        raise ConfigError("--jobs: with --scheduler the cluster's workers set how many trials run")
    if a.jobs is not None and a.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    study, text = plan_study(a.scenario, a.trials, a.seed, tuple(a.set or ()), a.grid or ())
    out = Path(a.out) if a.out else default_out(study)
    show = None if a.quiet else StudyProgress(study, out)
    try:
        s = run_study(
            study,
            text,
            out=out,
            jobs=a.jobs or 1,
            backend=a.backend,
            scheduler=a.scheduler,
            resume=a.resume,
            timeout_s=a.timeout_s,
            log_root=a.log_dir,
            progress=show,
        )
    except KeyboardInterrupt:
        if show is not None:
            show.end()
        print(
            f"interrupted: the trials that were running are lost, {out} keeps the others "
            "(run again with --resume to go on)",
            file=sys.stderr,
        )
        return 130
    if show is not None:
        show.end()
    print(summary_table(s))
    if s["study"]["grid"]:
        print(cell_table(Study.from_definition(s["study"]), s["results"]))
    print(f"results: {s['out']}  (qddhand batch-report {s['out']} -o PLOT.png)")
    if s["error"]:
        return 2
    return 0 if s["fail"] == 0 else 1


def add_command(sub: Any) -> argparse.ArgumentParser:
    """Register ``batch`` and ``batch-report`` on the CLI's subparsers (handler in ``fn``)."""
    s = sub.add_parser(
        "batch",
        help="success rate of a scenario over randomised trials and grids (local or Dask)",
        description="Run a scenario's trials (values drawn from its [random] table, keys swept "
        "by --grid) on stacks of their own, here or on a Dask cluster; stream each trial's "
        "verdict and metrics to a JSON Lines file (--resume goes on with a stopped study); "
        "show progress, then pass / fail / error counts and the success rate with its 95 % "
        "Wilson interval (per grid cell).",
        epilog="exit codes: 0 every trial passed, 1 a trial failed, 2 a trial gave no outcome "
        "(an error) or bad input, 130 interrupted. Examples: qddhand batch smack_snatch "
        "--trials 50 --jobs 2;  qddhand batch "
        "smack_snatch --trials 10 --grid task.k_n_m=[100,100],[200,200] --grid "
        "world.wrist.dip.speed_m_s=0.3,0.6,0.9 --backend dask --scheduler tcp://HOST:8786",
    )
    s.add_argument("scenario", help="scenario name or path (its [random] table is drawn from)")
    s.add_argument("--trials", type=int, default=20, help="trials per grid cell (default 20)")
    s.add_argument("--seed", type=int, default=0, help="picks the randomised values")
    s.add_argument(
        "--grid",
        action="append",
        metavar="KEY=V1,V2,...",
        help="sweep a dotted scenario key over TOML values (repeat: the cross product)",
    )
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override for every trial")
    s.add_argument(
        "--backend",
        choices=("local", "dask"),
        default="local",
        help="local: threads of this process; dask: a Dask cluster (default local)",
    )
    s.add_argument(
        "--jobs",
        type=int,
        help="trials at a time: threads (local) or LocalCluster workers (dask); default 1",
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://HOST:8786) whose workers run the trials",
    )
    s.add_argument(
        "--out",
        help="JSON Lines results (default batch/NAME_seedS_nN[_grid-HASH].jsonl)",
    )
    s.add_argument(
        "--resume",
        action="store_true",
        help="go on with --out's study: skip its recorded trials (same scenario and options)",
    )
    s.add_argument("--timeout-s", type=float, default=20.0, help="per-wait timeout of a trial")
    s.add_argument(
        "--log-dir",
        default="logs/batch",
        help="root of the trials' log directories (default "
        "logs/batch, on the host that runs each trial)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress")
    s.set_defaults(fn=cmd_batch)
    add_report_command(sub)
    return s
