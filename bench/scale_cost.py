"""Benchmark: how the stack's cost grows with the finger count and the number of hands.

In one run on this machine, the configurations interleaved, ``--repeat`` times each:
  * 2, 3 and 4 fingers: ``press`` (the paper's hand, one finger presses), ``press3`` (the
    three-finger hand, every finger on its own scale) and ``press4`` (the four-finger hand);
  * 1 and 2 hands: ``press`` on one router, once alone and twice at the same time (each
    hand its own physics, boards, coordinator and recorder).
For each: the lockstep real-time factor (the slowest hand's), the whole stack's CPU per
simulated second (``wait4`` of every process, start-up netted out by a 0.2 s run; with two
hands per simulated second of one hand, i.e. of both hands' work), and in a realtime run of
``--rt-duration`` s every 1 kHz loop's deadline misses (the worst loop) and p99 jitter.
Prints medians, the ratio of each figure to the two-finger one-hand stack measured in the
same run, and the issue's targets (three fingers: RTF >= 1.5 and misses <= 1%; two hands:
RTF >= 1.0 each).

    ./dev bench scale_cost [--repeat 3] [--duration 5] [--rt-duration 10] [--rt-priority N]

``--rt-priority N`` runs every configuration's loop services under SCHED_FIFO at N, their
other threads at N - 1 (QDD_RT_PRIORITY, docs/design.md §9; 0, the default: normal
scheduling).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from lockstep_rtf import checked, lockstep_and_realtime_parser, per_sim_s  # noqa: E402
from realtime_jitter import stack  # noqa: E402
from results import add_save_option, keep  # noqa: E402

from qddhand.services.shell.config import fifo_priority_arg  # noqa: E402

# name: (scenario, hands)
CONFIGS = {
    "2 fingers": ("press", 1),
    "3 fingers": ("press3", 1),
    "4 fingers": ("press4", 1),
    "2 hands": ("press", 2),
}
BASE = "2 fingers"  # = 1 hand


def measure(name: str, a: argparse.Namespace, tmp: Path, i: int) -> dict[str, float]:
    scenario, hands = CONFIGS[name]
    tag = f"{i}_{name.replace(' ', '')}"
    ls = per_sim_s(
        REPO, a.duration, tmp, tag, cli="qddhand", mode="auto", scenario=scenario, hands=hands
    )
    d = tmp / f"rt_{tag}"
    d.mkdir()
    loops = stack(a.rt_duration, d, scenario=scenario, hands=hands)
    fast = [s for n, s in loops.items() if "1 kHz" in n]
    return {
        "rtf": ls["rtf_min"],
        "cpu": ls["cpu_total"],
        "miss": max(s["miss"] for s in fast),
        "p99": max(s["p99"] for s in fast),
    }


def main() -> None:
    ap = lockstep_and_realtime_parser(__doc__)
    ap.add_argument(
        "--only", default=",".join(CONFIGS), help="configurations, comma-separated (default all)"
    )
    ap.add_argument(
        "--rt-priority",
        type=fifo_priority_arg,
        default=0,
        metavar="N",
        help="SCHED_FIFO priority of every configuration's loop services (0: off, the default)",
    )
    add_save_option(ap)
    a = checked(ap.parse_args())
    os.environ["QDD_RT_PRIORITY"] = str(a.rt_priority)  # both clocks' stacks inherit it
    names = [n.strip() for n in a.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown or not names:
        raise SystemExit(f"error: --only takes some of: {', '.join(CONFIGS)} (got {a.only!r})")
    if a.save and (BASE not in names or len(names) < 2):
        raise SystemExit(f"error: --save needs {BASE!r} and another configuration in --only")
    runs: dict[str, list[dict[str, float]]] = {n: [] for n in names}
    with tempfile.TemporaryDirectory() as d:
        for i in range(a.repeat):
            for n in names:
                scenario, hands = CONFIGS[n]
                print(
                    f"run {i + 1}/{a.repeat}, {n}: {scenario} x{hands}, lockstep {a.duration:g} s "
                    f"(and 0.2 s), realtime {a.rt_duration:g} s ...",
                    flush=True,
                )
                runs[n].append(measure(n, a, Path(d), i))
    med = report(runs)
    if a.save:
        b, others = med[BASE], [n for n in med if n != BASE]
        head = "3 fingers" if "3 fingers" in med else others[0]
        keep(
            "scale_cost",
            "lockstep real-time factor of a bigger stack (three fingers; four fingers and two "
            "hands on one router in extra) against the two-finger, one-hand press",
            figure=f"RTF {med[head]['rtf']:.2f} ({head})",
            baseline=f"RTF {b['rtf']:.2f} ({BASE})",
            ratio=med[head]["rtf"] / b["rtf"],
            extra={
                n: f"RTF x{med[n]['rtf'] / b['rtf']:.2f}, CPU x{med[n]['cpu'] / b['cpu']:.2f}, "
                f"RT misses {100 * med[n]['miss']:.2f} %"
                for n in others
            },
        )


def report(runs: dict[str, list[dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Prints the medians, the ratios and the targets; the medians per configuration."""
    med = {n: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for n, rs in runs.items()}
    base = med.get(BASE)
    print()
    print(
        f"{'configuration':16s} {'lockstep RTF':>12s} {'CPU core-s/sim-s':>17s} "
        f"{'RT misses %':>12s} {'RT p99 us':>10s}   runs (RTF)"
    )
    for n, v in med.items():
        rel = ""
        if base and n != BASE:
            rel = f"  RTF x{v['rtf'] / base['rtf']:.2f}, CPU x{v['cpu'] / base['cpu']:.2f}"
        each = ", ".join(f"{r['rtf']:.2f}" for r in runs[n])
        print(
            f"{n:16s} {v['rtf']:12.2f} {v['cpu']:17.2f} {100 * v['miss']:12.2f} "
            f"{v['p99']:10.0f}   {each}{rel}"
        )
    print()
    if "3 fingers" in med:
        t = med["3 fingers"]
        ok = t["rtf"] >= 1.5 and t["miss"] <= 0.01
        print(
            f"target 3 fingers: lockstep RTF >= 1.5 and misses <= 1%: {'met' if ok else 'NOT met'}"
        )
    if "2 hands" in med:
        ok = med["2 hands"]["rtf"] >= 1.0
        print(f"target 2 hands: lockstep RTF >= 1.0 each: {'met' if ok else 'NOT met'}")
    return med


if __name__ == "__main__":
    main()
