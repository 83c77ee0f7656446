"""A bench run kept as a row of the benchmarks page (docs/benchmarks.md, generated from
``bench/results/NAME.jsonl`` by docs/hooks/reference.py).

Every bench takes ``--save``: its headline figure, the baseline it measured in the same run
and their ratio go into its file with the date, the machine (cores, CPU model) and the
commit, so the page compares runs by the ratio, which the machine's load moves far less
than the absolute figures."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def add_save_option(ap: argparse.ArgumentParser) -> None:
    """``--save``: keep this run's row (bench/results/NAME.jsonl, the benchmarks page)."""
    ap.add_argument(
        "--save",
        action="store_true",
        help="keep this run as a row of the benchmarks page (bench/results/NAME.jsonl)",
    )


def machine() -> dict:
    """Cores and CPU model of this machine."""
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count() or 0, "cpu": cpu}


def commit() -> str:
    """The checkout's commit, ``+dirty`` when it has uncommitted changes."""
    root = RESULTS.parent.parent
    try:
        rev = _git(root, "rev-parse", "HEAD")
        dirty = _git(root, "status", "--porcelain", "-uno")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=True
    ).stdout.strip()


def keep(
    bench: str, what: str, *, figure: str, baseline: str, ratio: float, extra: dict | None = None
) -> Path:
    """Append one row to bench/results/``bench``.jsonl and say so. ``what``: one line on
    what the bench measures; ``figure``/``baseline``: the headline value and the same-run
    baseline, with units; ``ratio``: figure over baseline (the page's column)."""
    RESULTS.mkdir(exist_ok=True)
    row = {
        "bench": bench,
        "what": what,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine(),
        "commit": commit(),
        "figure": figure,
        "baseline": baseline,
        "ratio": round(ratio, 3),
        **({"extra": extra} if extra else {}),
    }
    path = RESULTS / f"{bench}.jsonl"
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
    print(f"kept: {path.relative_to(RESULTS.parent.parent)} (ratio {row['ratio']})")
    return path
