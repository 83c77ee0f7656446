"""Where the trials of a batch study run: threads of this process, or a Dask cluster.

Either way one trial is :func:`run_trial`: the whole stack of ``qddhand run`` (launcher.py)
on the machine that runs it, on a free port, with a hand id and a log directory of its own,
so trials that share a host never meet. A backend takes :class:`TrialSpec` s and yields
``(spec, row)`` as trials finish; trials stopped by an interruption yield nothing.

Dask (``distributed``): without a scheduler address, a ``LocalCluster`` of ``jobs`` worker
processes on this machine (one trial at a time each); with one, its workers (started with
``dask worker ADDRESS --nthreads 1``, each with this project installed). No more trials are
handed out than the cluster has worker threads, so an interruption or a lost scheduler
loses only the trials that were running. The scheduler is set to retry a trial once when
its worker dies (``allowed_failures = 1``); the second death is recorded as an error.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import threading
import time
import uuid
from collections.abc import Iterable, Iterator
from concurrent.futures import CancelledError, ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from qddhand.services.errors import ServiceError

#: the loggers to which distributed gives handlers of its own (on stderr): to a file instead
DASK_LOGGERS = ("distributed", "distributed.client")


#: Dask's own periodic work, which a LocalCluster's processes would take from the stacks'
#: cores (idle, 0.095 cores with the defaults, 0.013 so): no profiler sampling the trials'
#: threads every 10 ms, no 20 ms event-loop tick, the dashboard's metrics every 5 s
QUIET_CLUSTER = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "5s",
}


class SchedulerLost(ServiceError):
    """The connection to the Dask scheduler broke during a study."""


#: row fields that tell how and where a trial ran, not what it gave (they differ between runs)
RUN_FIELDS = ("wall_s", "worker", "log_dir")


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """What a worker needs to run one trial (sent to Dask workers as it is)."""

    trial: int
    scenario_name: str  # the file's stem
    scenario_text: str  # the workers run the file the study was checked with
    sets: tuple[str, ...]  # the trial's overrides, then the study's --set
    seed: int
    timeout_s: float
    log_dir: str


def failure_cause(verdict: Any, failed: str) -> str:
    """Short cause of a trial that did not pass: the run error, or the judge's failed checks."""
    if failed:
        return f"error: {failed.splitlines()[0][:80]}"
    if verdict is None:
        return "no verdict"
    reason = verdict.reason
    if reason.startswith("failed: "):
        return reason[len("failed: ") :].split(";", 1)[0].strip()
    return reason[:80]


def error_row(reason: str, worker: str, log_dir: str) -> dict[str, Any]:
    """The row of a trial that gave no outcome (its worker died, the launcher raised)."""
    return {
        "status": "error",
        "code": 2,
        "reason": reason,
        "cause": f"error: {reason.splitlines()[0][:80]}",
        "metrics": {},
        "wall_s": None,
        "worker": worker,
        "log_dir": log_dir,
    }


def run_trial(spec: TrialSpec, worker: str, stop: threading.Event | None = None) -> dict | None:
    """Run one trial on a fresh local stack; its row, or None if ``stop`` interrupted it."""
    from qddhand.launcher import EXIT_FAIL, EXIT_PASS, RunOptions, run

    log_dir = Path(spec.log_dir)
    t0 = time.monotonic()
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        scenario = log_dir / f"{spec.scenario_name}.toml"
        scenario.write_text(spec.scenario_text)
        res = run(
            RunOptions(
                scenario=str(scenario),
                hand_id=f"b{uuid.uuid4().hex[:8]}",
                seed=spec.seed,
                sets=spec.sets,
                record=False,
                log_dir=str(log_dir),
                timeout_s=spec.timeout_s,
                quiet=True,
                stop=stop,
            ),
            out=lambda s: None,
        )
    except (ServiceError, OSError) as e:
        return error_row(f"{type(e).__name__}: {e}", worker, spec.log_dir)
    if res.failed == "interrupted":
        return None
    v = res.verdict
    status = {EXIT_PASS: "pass", EXIT_FAIL: "fail"}.get(res.code, "error")
    return {
        "status": status,
        "code": res.code,
        "reason": v.reason if v else res.failed,
        "cause": "" if status == "pass" else failure_cause(v, res.failed),
        "metrics": dict(v.metrics) if v else {},
        "wall_s": round(time.monotonic() - t0, 3),
        "worker": worker,
        "log_dir": res.log_dir,
    }


class LocalBackend:
    """``jobs`` trials at a time, each in a thread of this process."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self.stop = threading.Event()

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()

    def _one(self, spec: TrialSpec) -> dict | None:
        return run_trial(spec, threading.current_thread().name, self.stop)

    def run(self, specs: Iterable[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        pool = ThreadPoolExecutor(self.jobs, thread_name_prefix="local")
        try:
            futures = {pool.submit(self._one, s): s for s in specs}
            for f in as_completed(futures):
                row = f.result()
                if row is not None:
                    yield futures[f], row
        finally:  # done, interrupted or abandoned: running stacks stop, queued trials never start
            self.stop.set()
            pool.shutdown(wait=True, cancel_futures=True)


def _dask_trial(spec: TrialSpec) -> dict | None:
    """run_trial on a Dask worker (named by its address)."""
    from distributed import get_worker

    return run_trial(spec, get_worker().address)


class DaskBackend:
    """Trials on a Dask cluster: a LocalCluster of ``jobs`` workers, or ``scheduler``'s.
    Dask's own log goes to ``log_path``."""

    def __init__(self, scheduler: str | None, jobs: int, log_path: Path) -> None:
        try:
            import dask
            import distributed
        except ImportError:
            raise ServiceError("--backend dask needs Dask: pip install -e '.[dask]'") from None

        log_path.parent.mkdir(parents=True, exist_ok=True)
        loggers = [logging.getLogger(n) for n in DASK_LOGGERS]
        self._logging = [(lg, lg.handlers, lg.propagate) for lg in loggers]
        for lg in loggers:
            lg.handlers, lg.propagate = [], True
        loggers[0].handlers, loggers[0].propagate = [logging.FileHandler(log_path)], False
        self.address = scheduler or "a LocalCluster"
        self.cluster = None
        try:
            if scheduler:
                self.client = distributed.Client(scheduler, timeout=10)
            else:
                with dask.config.set(QUIET_CLUSTER):
                    self.cluster = distributed.LocalCluster(
                        n_workers=jobs,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address=None,
                        silence_logs=logging.CRITICAL,
                    )
                    self.client = distributed.Client(self.cluster)
                self.address = self.cluster.scheduler_address
        except (OSError, TimeoutError, ValueError) as e:
            self.close()
            raise ServiceError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None

        def retry_once(dask_scheduler: Any) -> None:  # sent by value: any scheduler takes it
            dask_scheduler.allowed_failures = 1

        self.client.run_on_scheduler(retry_once)
        try:  # the workers' imports, before the first trial
            self.client.run(importlib.import_module, "qddhand.launcher")
        except ImportError as e:
            self.close()
            raise ServiceError(f"a Dask worker cannot run trials ({e}): install qddhand") from None

    def __enter__(self) -> DaskBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            self.client.close(timeout=5)
        if self.cluster is not None:
            self.cluster.close(timeout=10)  # its workers go, and their stacks with them
        for lg, handlers, propagate in self._logging:
            for h in set(lg.handlers) - set(handlers):
                h.close()
            lg.handlers, lg.propagate = handlers, propagate

    def _lost(self) -> SchedulerLost:
        return SchedulerLost(f"lost the Dask scheduler at {self.address}")

    def run(self, specs: Iterable[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        from distributed import as_completed as dask_completed
        from distributed.comm import CommClosedError
        from distributed.scheduler import KilledWorker

        todo = iter(specs)
        running: dict[Any, TrialSpec] = {}
        done = dask_completed()
        token = uuid.uuid4().hex[:8]

        def hand_out() -> None:  # as many trials as the cluster has threads (at least one)
            try:
                slots = max(1, sum(self.client.nthreads().values()))
            except (OSError, CommClosedError):
                raise self._lost() from None
            while len(running) < slots and (s := next(todo, None)) is not None:
                f = self.client.submit(_dask_trial, s, key=f"qddhand-trial-{token}-{s.trial}")
                running[f] = s
                done.add(f)

        hand_out()
        try:
            for f in done:
                spec = running.pop(f)
                try:
                    row = f.result()
                except KilledWorker as e:
                    row = error_row(
                        f"its worker died twice (last {e.last_worker.address}; see its log)",
                        e.last_worker.address,
                        spec.log_dir,
                    )
                except CancelledError:
                    raise self._lost() from None
                except Exception as e:  # raised on the worker (e.g. qddhand missing there)
                    row = error_row(f"{type(e).__name__}: {e}", "?", spec.log_dir)
                if row is not None:
                    yield spec, row
                hand_out()
        finally:
            if running and self.client.status == "running":
                self.client.cancel(list(running))
