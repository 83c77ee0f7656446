"""The examples stay as small as a user's first node should be (issue bounds: the slip
detector at most 40 lines and its overlay at most 10, the PD controller at most 60, the
gain tuner at most 80), and each imports the stack only through the public APIs (qddhand,
qddhand.api) or the pure hand model, beside numpy and the standard library."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = {
    "examples/slip_detector/slip.py": 40,
    "examples/slip_detector/compose.yaml": 10,
    "examples/my_controller/pd.py": 60,
    "examples/tune_gains.py": 80,
    "examples/random_policy.py": 40,
}
PUBLIC = ("qddhand", "qddhand.api", "qddhand.gym", "qddhand.hand_model", "numpy", "gymnasium")
STDLIB = ("argparse", "math", "random")


@pytest.mark.parametrize("path", BOUNDS)
def test_an_example_is_within_its_bound(path):
    n = len((ROOT / path).read_text().splitlines())
    assert n <= BOUNDS[path], f"{path}: {n} lines (at most {BOUNDS[path]})"


@pytest.mark.parametrize("path", [p for p in BOUNDS if p.endswith(".py")])
def test_an_example_node_imports_only_the_public_api(path):
    tree = ast.parse((ROOT / path).read_text())
    mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    mods += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    bad = [
        m
        for m in mods
        if m not in (*PUBLIC, *STDLIB) and not m.startswith(("qddhand.api.", "qddhand.hand_model."))
    ]
    assert not bad, f"{path} imports {bad}: an example uses {', '.join(PUBLIC)}"


@pytest.mark.stack
def test_tune_gains_runs_the_cross_entropy_method_on_press():
    """examples/tune_gains.py with a tiny budget: real runs of the stack, a best gain found."""
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "tune_gains.py"), "--iterations", "2",
         "--samples", "2", "--elite", "1", "--target-n", "1.5"],
        cwd=ROOT, capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines[:2]] == ["iteration 1", "iteration 2"], r.stdout
    assert lines[-1].startswith("best: k_y = ") and "against 1.5 N" in lines[-1], r.stdout


@pytest.mark.stack
def test_random_policy_runs_episodes_on_the_env():
    """examples/random_policy.py with a tiny budget: two short episodes to their verdicts."""
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "random_policy.py"), "--episodes", "2",
         "--duration-s", "0.5"],
        cwd=ROOT, capture_output=True, text=True, timeout=240, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["episode 0", "episode 1"], r.stdout
    assert all("scale force" in ln for ln in lines), r.stdout
