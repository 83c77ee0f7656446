"""Every benchmark in bench/ answers ``--help`` (it imports, and its options parse): the
benchmarks are not run in CI (they take minutes and their figures are the machine's), but a
bench that no longer starts is found here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
SCRIPTS = sorted(p.name for p in BENCH.glob("*.py") if p.name != "results.py")


@pytest.mark.parametrize("name", SCRIPTS)
def test_the_bench_answers_help(name):
    r = subprocess.run(
        [sys.executable, str(BENCH / name), "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 0 and r.stdout.startswith("usage:"), r.stdout + r.stderr
    assert "--save" in r.stdout  # its run can be kept on the benchmarks page
