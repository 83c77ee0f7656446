"""``qddhand batch-report RESULTS.jsonl``: what a batch study's results say, per grid cell.

Prints the study, how far it got (a running or stopped study shows its progress), the
pass / fail / error counts with the success rate and its 95 % Wilson interval (over the
trials that gave an outcome: errors are not failures of the scenario) overall and per grid
cell, and the median of each verdict metric per cell. ``-o PNG`` plots the success rate
and the metrics per cell: heat maps over a 2-key grid, bars otherwise.
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from qddhand.batch_plan import STATUSES, Study, by_cell, tally
from qddhand.batch_results import read_results

#: metrics shown per cell unless --metrics says which
DEFAULT_METRICS = 6


def duration_text(s: float) -> str:
    """``42 s``, ``12 min``, ``3.2 h``."""
    if s < 120:
        return f"{s:.0f} s"
    return f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def summary_table(s: Mapping[str, Any]) -> str:
    """Counts, success rate, Wilson interval and causes of a tally (batch_plan.tally)."""
    lo, hi = s["wilson95"]
    judged = s["pass"] + s["fail"]
    lines = [
        f"scenario {s['scenario']}: {s['trials']} trials, {s['pass']} pass, {s['fail']} fail, "
        f"{s['error']} error",
        f"  success rate   {100 * s['success_rate']:.1f} % of {judged} with an outcome"
        + (" (errors are not counted)" if s["error"] else ""),
        f"  95 % CI        [{100 * lo:.1f} %, {100 * hi:.1f} %] (Wilson)",
    ]
    if s["causes"]:
        lines.append("  causes (fail, error):")
        width = max(len(c) for c in s["causes"])
        for cause, n in s["causes"].items():
            lines.append(f"    {cause:<{width}}  {n}")
    return "\n".join(lines)


def metric_names(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return sorted({k for r in rows for k in r["metrics"]})


def cell_stats(study: Study, rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]) -> list:
    """Per grid cell: (cell, tally, {metric: median over its trials with an outcome})."""
    out = []
    for cell, group in by_cell(study, rows):
        judged = [r for r in group if r["status"] != "error"]
        med = {}
        for m in metrics:
            vs = [r["metrics"][m] for r in judged if m in r["metrics"]]
            med[m] = statistics.median(vs) if vs else math.nan
        out.append((cell, tally(group), med))
    return out


def cell_table(
    study: Study, rows: Sequence[Mapping[str, Any]], metrics: Sequence[str] | None = None
) -> str:
    """One line per grid cell: its values, counts, success rate, Wilson interval, medians."""
    metrics = list(metrics if metrics is not None else metric_names(rows)[:DEFAULT_METRICS])
    head = [*(study.keys or ["cell"]), "trials", *STATUSES, "rate", "95 % CI"]
    table = [head + [f"{m} (median)" for m in metrics]]
    for cell, t, med in cell_stats(study, rows, metrics):
        lo, hi = t["wilson95"]
        n = t["pass"] + t["fail"]
        rate = f"{100 * t['success_rate']:.0f} %" if n else "-"
        table.append(
            [*(list(cell.values()) or ["all"]), *(str(t[k]) for k in ("trials", *STATUSES))]
            + [rate, f"{100 * lo:.0f}-{100 * hi:.0f} %"]
            + ["-" if math.isnan(v) else f"{v:.4g}" for v in med.values()]
        )
    widths = [max(len(r[i]) for r in table) for i in range(len(head) + len(metrics))]
    return "\n".join(
        ("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))).rstrip()
        for r in table
    )


def _label(cell: Mapping[str, str]) -> str:
    return ", ".join(cell.values()) or "all trials"


def plot_cells(
    study: Study, rows: Sequence[Mapping[str, Any]], path: Path, metrics: Sequence[str]
) -> Path:
    """Success rate, then each metric's median, per cell: heat maps for 2 grid keys, bars
    (the success rate with its Wilson interval) otherwise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    stats = cell_stats(study, rows, metrics)
    panels = ["success rate", *metrics]
    ncols = min(3, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 4.2 * nrows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.axis("off")
    rates = [t["success_rate"] if t["pass"] + t["fail"] else math.nan for _, t, _ in stats]
    counts = [f"{t['pass']}/{t['pass'] + t['fail']}" for _, t, _ in stats]
    for ax, panel in zip(axes.flat, panels, strict=False):
        vals = rates if panel == "success rate" else [med[panel] for _, _, med in stats]
        if len(study.keys) == 2:
            (ky, vy), (kx, vx) = study.grid
            grid = np.array(vals, dtype=float).reshape(len(vy), len(vx))
            rate = panel == "success rate"
            im = ax.imshow(grid, cmap="RdYlGn" if rate else "viridis", aspect="auto",
                           vmin=0 if rate else None, vmax=1 if rate else None)  # fmt: skip
            for (i, j), v in np.ndenumerate(grid):
                text = counts[i * len(vx) + j] if rate else f"{v:.3g}"
                ax.text(j, i, text, ha="center", va="center", fontsize=8)
            ax.set_xticks(range(len(vx)), vx, rotation=30, ha="right")
            ax.set_yticks(range(len(vy)), vy)
            ax.set_xlabel(kx)
            ax.set_ylabel(ky)
            fig.colorbar(im, ax=ax)
        else:
            x = range(len(stats))
            if panel == "success rate":
                ci = [(0.0, 0.0) if math.isnan(r) else (r - t["wilson95"][0], t["wilson95"][1] - r)
                      for r, (_, t, _) in zip(rates, stats, strict=True)]  # fmt: skip
                ax.bar(x, rates, yerr=np.array(ci).T.clip(0), capsize=3, color="tab:green")
                for i, c in enumerate(counts):
                    ax.text(i, 0.02, c, ha="center", fontsize=8)
                ax.set_ylim(0, 1.05)
            else:
                ax.bar(x, vals, color="tab:blue")
            ax.set_xticks(list(x), [_label(c) for c, _, _ in stats], rotation=30, ha="right")
            ax.set_xlabel(" / ".join(study.keys) or "")
        ax.set_title(panel if panel == "success rate" else f"{panel} (median)", fontsize=10)
    t = tally(rows)
    lo, hi = t["wilson95"]
    fig.suptitle(
        f"{study.scenario}: {t['pass']}/{t['pass'] + t['fail']} pass "
        f"({100 * t['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %), "
        f"{t['error']} error"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_batch_report(a: argparse.Namespace) -> int:
    from qddhand.services.errors import ConfigError

    head, rows = read_results(a.results)
    study = Study.from_definition(head["study"])
    names = metric_names(rows)
    if a.metrics is not None:
        metrics = [m for m in a.metrics.split(",") if m]
        unknown = sorted(set(metrics) - set(names))
        if unknown:
            raise ConfigError(f"--metrics {unknown[0]}: not a metric of these trials "
                              f"(known: {', '.join(names)})")  # fmt: skip
    else:
        metrics = names[:DEFAULT_METRICS]
    grid = "  ".join(f"{k}={','.join(v)}" for k, v in study.grid)
    print(
        f"study: {study.scenario}, seed {study.seed}, {study.trials} trials per cell"
        + (f", grid {grid}" if grid else "")
        + (f", --set {' '.join(study.sets)}" if study.sets else "")
    )
    p = head.get("progress", {})
    if len(rows) < study.total:
        eta = p.get("eta_s")
        print(
            f"{len(rows)} of {study.total} trials recorded (state {p.get('state', '?')}"
            + (f", ETA {duration_text(eta)} at {p.get('trials_per_min')}/min" if eta else "")
            + ")"
        )
    print(summary_table({"scenario": study.scenario, **tally(rows)}))
    print(cell_table(study, rows, metrics))
    if len(names) > len(metrics) and a.metrics is None:
        print(f"  ({len(names) - len(metrics)} more metrics: --metrics NAME,... picks them)")
    if a.output:
        print(f"plot: {plot_cells(study, rows, Path(a.output), metrics)}")
    return 0


def add_command(sub: Any) -> argparse.ArgumentParser:
    """Register ``batch-report`` on the CLI's subparsers (handler in ``fn``)."""
    s = sub.add_parser(
        "batch-report",
        help="success rate per grid cell of a batch's results, with a Wilson interval and a plot",
        description=__doc__.split("\n\n", 1)[1].replace("\n", " "),
        epilog="exit codes: 0 done, 2 bad input",
    )
    s.add_argument("results", help="a results file of `qddhand batch` (JSON Lines)")
    s.add_argument("-o", "--output", metavar="PNG", help="plot the cells to this PNG")
    s.add_argument(
        "--metrics",
        metavar="NAME,...",
        help=f"the verdict metrics to show (default the first {DEFAULT_METRICS} by name)",
    )
    s.set_defaults(fn=cmd_batch_report)
    return s
