"""Benchmark: batch throughput, local --jobs 1 and --jobs 2 against a Dask LocalCluster of
2 worker processes, measured in one run.

Each round runs the same study (--trials randomised smack_snatch trials, 2 s simulated each)
once per mode, the modes interleaved so that machine drift hits all alike. Per mode:
simulated seconds per wall second (trials x duration / the study's wall time, from the call
to its summary, the cluster's start included), median over the rounds, and the ratio to
local --jobs 1. The cluster's overhead per trial is its wall time less that of local
--jobs 2 (the same two trials at a time), in worker-seconds per trial, from the cluster up
to the last trial recorded, and with its start and stop (a fixed cost per study) amortised;
the issue's bound is 10 % of a 2 s trial. Checks that every mode gave the same trials
(every field but the run fields).

    ./dev bench batch_throughput [--repeat 3] [--trials 8] [--duration 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from results import add_save_option, keep

from qddhand.batch import run_batch
from qddhand.batch_backends import RUN_FIELDS

MODES = {
    "local --jobs 1": {"backend": "local", "jobs": 1},
    "local --jobs 2": {"backend": "local", "jobs": 2},
    "dask, 2 workers": {"backend": "dask", "jobs": 2},
}
BOUND = 0.10  # of a 2 s trial


def one(mode: str, trials: int, duration_s: float, d: Path, n: int) -> dict:
    """One study: its wall s, the wall s from the backend up to the last trial recorded, the
    trials' own wall s (summed) and outcomes."""
    marks: list[float] = []  # progress calls: once the backend is up, then per trial
    t0 = time.monotonic()
    s = run_batch(
        "smack_snatch",
        trials,
        sets=[f"duration_s={duration_s}"],
        out=d / f"r{n}.jsonl",
        log_root=str(d / "logs"),
        progress=lambda fig: marks.append(time.monotonic()),
        **MODES[mode],
    )
    return {
        "wall": time.monotonic() - t0,
        "running": marks[-1] - marks[0],
        "trial_s": sum(r["wall_s"] for r in s["results"]),
        "rows": [{k: v for k, v in r.items() if k not in RUN_FIELDS} for r in s["results"]],
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="rounds of every mode")
    ap.add_argument("--trials", type=int, default=8, help="trials per study")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated s per trial")
    add_save_option(ap)
    a = ap.parse_args()
    runs: dict[str, list[dict]] = {m: [] for m in MODES}
    same = True
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeat):
            for j, mode in enumerate(MODES):
                print(f"round {i + 1}/{a.repeat}: {mode}, {a.trials} trials ...", flush=True)
                runs[mode].append(one(mode, a.trials, a.duration, Path(tmp), i * 3 + j))
            same &= all(runs[m][-1]["rows"] == runs["local --jobs 1"][-1]["rows"] for m in MODES)
    n = a.trials

    def med(mode: str, f) -> float:
        return statistics.median(f(r) for r in runs[mode])

    print(f"\n{'mode':18}{'wall s':>9}{'sim s / wall s':>17}{'vs --jobs 1':>13}")
    base = med("local --jobs 1", lambda r: r["wall"])
    for m in MODES:
        w = med(m, lambda r: r["wall"])
        print(f"{m:18}{w:9.1f}{n * a.duration / w:17.3f}{base / w:12.2f}x")
    local2, dask = "local --jobs 2", "dask, 2 workers"
    # worker-s per trial once up = the trial's own wall + its slot's idle time (hand-out)
    slot = {m: med(m, lambda r: 2 * r["running"] / n) for m in (local2, dask)}
    trial = {m: med(m, lambda r: r["trial_s"] / n) for m in (local2, dask)}
    fixed = med(dask, lambda r: r["wall"] - r["running"])
    over = slot[dask] - slot[local2]
    print(f"\nper trial, once up      {'worker-s':>9}{'own wall':>10}{'hand-out':>10}")
    for m in (local2, dask):
        print(f"{m:24}{slot[m]:9.3f}{trial[m]:10.3f}{slot[m] - trial[m]:10.3f}")
    print(
        f"cluster overhead per trial: {over:+.3f} worker-s = {100 * over / 2.0:+.1f} % of a 2 s "
        f"trial (bound {100 * BOUND:.0f} %: " + ("met)" if over < BOUND * 2.0 else "NOT met)")
    )
    print(
        f"cluster start and stop, once per study: {fixed:.2f} s "
        f"(+{100 * 2 * fixed / n / 2.0:.1f} % of a 2 s trial over {n} trials)"
    )
    print(f"identical trials in every mode and round: {'yes' if same else 'NO'}")
    if a.save:
        wd, w2 = med(dask, lambda r: r["wall"]), med(local2, lambda r: r["wall"])
        keep(
            "batch_throughput",
            f"smack_snatch studies of {n} trials: a Dask LocalCluster of 2 workers against "
            "local --jobs 1 (simulated s per wall s)",
            figure=f"{n * a.duration / wd:.3f} sim s / wall s (dask, 2 workers)",
            baseline=f"{n * a.duration / base:.3f} sim s / wall s (local --jobs 1)",
            ratio=base / wd,
            extra={
                "local --jobs 2 vs --jobs 1": round(base / w2, 3),
                "cluster overhead per trial, worker-s": round(over, 3),
                "identical trials": same,
            },
        )


if __name__ == "__main__":
    main()
