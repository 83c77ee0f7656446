"""The examples stay as small as a user's first node should be (issue bounds: the slip
detector at most 40 lines and its overlay at most 10, the PD controller at most 60), and
each imports the stack only through the public API or the pure hand model."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = {
    "examples/slip_detector/slip.py": 40,
    "examples/slip_detector/compose.yaml": 10,
    "examples/my_controller/pd.py": 60,
}
PUBLIC = ("qddhand.api", "qddhand.hand_model", "numpy")


@pytest.mark.parametrize("path", BOUNDS)
def test_an_example_is_within_its_bound(path):
    n = len((ROOT / path).read_text().splitlines())
    assert n <= BOUNDS[path], f"{path}: {n} lines (at most {BOUNDS[path]})"


@pytest.mark.parametrize("path", [p for p in BOUNDS if p.endswith(".py")])
def test_an_example_node_imports_only_the_public_api(path):
    tree = ast.parse((ROOT / path).read_text())
    mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    mods += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    bad = [m for m in mods if not any(m == p or m.startswith(p + ".") for p in PUBLIC)]
    assert not bad, f"{path} imports {bad}: a node uses {', '.join(PUBLIC)}"
