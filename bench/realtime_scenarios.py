"""Benchmark: every scenario but the sweeps under ``--clock realtime``, ``--rounds`` times.

Each round runs each scenario once through the scripting API (``qddhand.run_scenario``),
recorded, at the run's default scheduling (or ``--rt-priority N``); a table per round
(verdict, the worst loop's deadline misses, the reason of a failure) and a summary: the
scenarios that passed in every round, and each failure's recording, kept for a look
(``qddhand info``, ``qddhand plot``). The lockstep verdicts are the baseline: the same
scenarios pass there by construction (the suite checks it).

    ./dev bench realtime_scenarios                 # 3 rounds, every scenario
    ./dev bench realtime_scenarios --rounds 1 --only hold_ball palm_regrasp
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from results import add_save_option, keep  # noqa: E402

import qddhand  # noqa: E402
from qddhand.scenarios.loader import list_scenarios  # noqa: E402
from qddhand.services.shell.config import fifo_priority_arg  # noqa: E402


def scenarios(only: list[str]) -> list[str]:
    """The scenarios to run: ``only``, else every packaged one but the force sweeps (their
    stages are minutes of lockstep work, judged on quasi-static forces)."""
    return only or [n for n, _ in list_scenarios() if "sweep" not in n]


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--rounds", type=int, default=3, help="rounds of every scenario (3)")
    ap.add_argument("--only", nargs="+", default=[], metavar="NAME", help="these scenarios")
    ap.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        help="the loops' SCHED_FIFO priority (0: normal scheduling; default: qddhand run's)",
    )
    ap.add_argument(
        "--keep", default="realtime-failures", help="directory for failed runs' recordings"
    )
    add_save_option(ap)
    a = ap.parse_args()
    if a.rounds < 1:
        ap.error("--rounds must be >= 1")
    names = scenarios(a.only)
    keep_dir = Path(a.keep)
    fails: list[tuple[int, str, str, Path | None]] = []
    passes = dict.fromkeys(names, 0)
    with tempfile.TemporaryDirectory() as d:
        for rnd in range(1, a.rounds + 1):
            print(f"round {rnd} of {a.rounds}: {len(names)} scenarios, realtime", flush=True)
            for name in names:
                record = Path(d) / f"{name}-{rnd}.mcap"
                try:
                    res = qddhand.run_scenario(
                        name, clock="realtime", record=record, rt_priority=a.rt_priority
                    )
                except (qddhand.ScenarioError, qddhand.ConfigError) as e:
                    print(f"error: {name}: {e}", file=sys.stderr)
                    return 2
                worst = max((o.missed for o in res.deadlines), default=0.0)
                mark = "PASS" if res.passed else "FAIL"
                print(f"  {name:20s} {mark}  worst loop {100 * worst:5.2f} % missed", flush=True)
                if res.passed:
                    passes[name] += 1
                    continue
                kept = None
                if res.recording and res.recording.exists():
                    keep_dir.mkdir(parents=True, exist_ok=True)
                    kept = keep_dir / record.name
                    res.recording.replace(kept)
                fails.append((rnd, name, res.reason or res.failed, kept))
    print()
    every = [n for n, k in passes.items() if k == a.rounds]
    print(f"passed in every round: {len(every)} of {len(names)}")
    for rnd, name, why, kept in fails:
        print(f"  round {rnd} {name}: {why}" + (f"\n    recording: {kept}" if kept else ""))
    if a.save:
        keep(
            "realtime_scenarios",
            f"every scenario but the sweeps in realtime, {a.rounds} rounds",
            figure=f"{len(every)} of {len(names)} scenarios passed in every round",
            baseline="the lockstep verdicts (all pass)",
            ratio=len(every) / len(names),
            extra={"rounds": a.rounds, "failures": [f"{r}:{n}" for r, n, _, _ in fails]},
        )
    return 0 if not fails else 1


if __name__ == "__main__":
    sys.exit(main())
