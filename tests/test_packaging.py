"""Packaging: pyproject's compatible ranges, the lock (constraints.txt) that ./dev and CI
install from, and an install without the lock, in a fresh venv, beside proto-plus (which
installs a top-level `proto`: qddhand's packages install under `qddhand.`, so both work)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def locked() -> dict[str, Version]:
    """The lock's pins, by canonical name."""
    out = {}
    for raw in (ROOT / "constraints.txt").read_text().splitlines():
        line = raw.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not NAME==VERSION"
            out[canonicalize_name(name)] = Version(version)
    return out


def requirements() -> list[Requirement]:
    """Every requirement of [project]: dependencies and every extra but qddhand's own."""
    reqs = [Requirement(r) for r in PYPROJECT["dependencies"]]
    for extra in PYPROJECT["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra if not r.startswith("qddhand")]
    return reqs


def test_the_dependencies_are_ranges_not_pins():
    pinned = [str(r) for r in requirements() if any(s.operator == "==" for s in r.specifier)]
    assert not pinned, f"exact pins belong in constraints.txt: {pinned}"


def test_the_lock_satisfies_every_range_of_pyproject():
    pins = locked()
    bad = []
    for r in requirements():
        v = pins.get(canonicalize_name(r.name))
        if v is None or v not in r.specifier:
            bad.append(f"{r}: locked {v}")
    assert not bad, "constraints.txt against pyproject.toml (./dev lock remakes it):\n" + "\n".join(
        bad
    )


@pytest.mark.stack
def test_a_fresh_venv_installs_qddhand_without_the_lock_beside_proto_plus(tmp_path):
    """`pip install .` (no lock) and proto-plus in one new venv; from outside the checkout,
    both `proto` packages import, each its own, and a recorded press passes."""
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("QDD_", "PYTHON"))}
    pip = [str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    r = subprocess.run([*pip, str(ROOT), "proto-plus"], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=900, check=False)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    probe = (
        "import proto, qddhand.proto, qddhand.api;"
        "assert hasattr(proto, 'Message') and hasattr(qddhand.proto, 'ProtoError');"
        "print(proto.__file__); print(qddhand.proto.__file__)"
    )
    r = subprocess.run([str(py), "-c", probe], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    theirs, ours = r.stdout.split()
    assert "site-packages/proto/" in theirs and "site-packages/qddhand/proto/" in ours
    rec = tmp_path / "press.mcap"
    run = [str(env_dir / "bin" / "qddhand"), "run", "press", "--record-path", str(rec)]
    r = subprocess.run([*run, "--log-dir", str(tmp_path / "logs")], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert r.returncode == 0 and "verdict: PASS" in r.stdout, r.stdout + r.stderr
    assert rec.stat().st_size > 0
    assert sys.prefix != str(env_dir)
