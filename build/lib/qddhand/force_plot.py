"""The paper's force / efficiency figure (Fig. Plot1-b) from a force_displacement verdict.

``qddhand force-plot [SCENARIO ...] [--out PNG]`` (or ``python -m
qddhand.force_plot``) runs each press sweep scenario on a local stack (default:
press_sweep_k050, press_sweep, press_sweep_k200)
and plots fingertip force (left axis) and efficiency = force / supply current (right axis)
against displacement (actual minus desired fingertip position orthogonal to the scale).
The points are the judge's per-stage means (verdict metrics ``stage<i>_*``).
"""

from __future__ import annotations

import argparse
import re
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path

DEFAULT = ("press_sweep_k050", "press_sweep", "press_sweep_k200")


def stages(metrics: Mapping[str, float]) -> list[dict[str, float]]:
    """Per-stage rows {disp_cm, force_n, supply_a?, efficiency_n_a?} in stage order."""
    idx = sorted({int(m.group(1)) for k in metrics if (m := re.match(r"stage(\d+)_", k))})
    out = []
    for i in idx:
        row = {k[len(f"stage{i}_") :]: v for k, v in metrics.items() if k.startswith(f"stage{i}_")}
        out.append(row)
    return out


def plot(runs: Sequence[tuple[str, Mapping[str, float]]], path: str | Path, dpi: int = 130) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax2 = ax.twinx()
    styles = ("o-", "s-", "^-", "d-")
    for n, (label, metrics) in enumerate(runs):
        rows = stages(metrics)
        d = [r["disp_cm"] for r in rows]
        st = styles[n % len(styles)]
        ax.plot(
            d,
            [r["force_n"] for r in rows],
            st,
            color="tab:blue",
            alpha=0.5 + 0.5 * (n == 1),
            label=f"force, {label} (fit {metrics.get('slope_n_cm', float('nan')):.3f} N/cm)",
        )
        if all("efficiency_n_a" in r for r in rows):
            ax2.plot(
                d,
                [r["efficiency_n_a"] for r in rows],
                st,
                color="tab:red",
                alpha=0.5 + 0.5 * (n == 1),
                label=f"efficiency, {label}",
            )
    ax.set_xlabel("displacement, actual - desired (cm)")
    ax.set_ylabel("fingertip force (N)", color="tab:blue")
    ax2.set_ylabel("efficiency, force / supply current (N/A)", color="tab:red")
    ax.grid(alpha=0.3)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower right")
    ax.set_title("Fingertip force and efficiency vs displacement (paper Fig. Plot1-b)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def run_and_plot(scenarios: Sequence[str], out: str | Path, dpi: int = 130) -> tuple[Path, list]:
    from qddhand.launcher import RunOptions, run

    runs, verdicts = [], []
    for name in scenarios:
        res = run(
            RunOptions(scenario=name, hand_id=f"p{uuid.uuid4().hex[:8]}", record=False, quiet=True),
            out=lambda s: None,
        )
        if res.verdict is None:
            raise RuntimeError(f"{name}: no verdict ({res.failed}, logs {res.log_dir})")
        k = res.verdict.metrics.get("slope_n_cm", 0.0)
        runs.append((f"{name}", res.verdict.metrics))
        verdicts.append((name, res.verdict, k))
    return plot(runs, out, dpi), verdicts


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("scenarios", nargs="*", default=list(DEFAULT), help="press sweep scenarios")
    ap.add_argument("--out", default="figures/force_efficiency.png", help="PNG path")
    ap.add_argument("--dpi", type=int, default=130, help="resolution (default 130)")


def add_command(sub) -> None:
    """``qddhand force-plot``."""
    s = sub.add_parser(
        "force-plot",
        help="run the press sweeps and plot force and efficiency vs displacement (paper figure)",
        description=__doc__.split("\n\n", 1)[0],
    )
    _arguments(s)
    s.set_defaults(fn=_run)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    _arguments(ap)
    return _run(ap.parse_args(argv))


def _run(a: argparse.Namespace) -> int:
    path, verdicts = run_and_plot(a.scenarios, a.out, a.dpi)
    ok = True
    for name, v, _ in verdicts:
        ok &= v.passed
        print(f"{name}: {'PASS' if v.passed else 'FAIL'} - {v.reason}")
    print(f"figure: {path}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
