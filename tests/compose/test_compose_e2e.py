"""`docker compose up` for real: scripts/docker-e2e as a subprocess.

The script installs the engine and Compose, starts a dockerd (no bridge, no iptables) unless
one runs, builds the base image and the project image offline, runs the default scenario,
checks the recording and its verdict, stops a running stack with `docker compose down`
and cleans up (see its header). It takes about a minute with warm caches, several minutes
cold.

Marked ``serial``: ``./dev test`` runs it alone after the parallel phase, so the lockstep
run in Docker does not share the two cores with the rest of the suite.

Under CI=true it always runs and must pass (the script never skips there). Elsewhere it runs
only with QDD_DOCKER_E2E=1; the script's own skip (exit 77: no root and no usable Docker)
becomes a pytest skip.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "docker-e2e"
CI = os.environ.get("CI", "").lower() in ("true", "1", "yes")
TIMEOUT_S = 900
EXIT_SKIP = 77


@pytest.mark.serial  # alone, after the parallel tests (./dev test, phase 2)
@pytest.mark.timeout(TIMEOUT_S + 60)
def test_docker_compose_end_to_end(tmp_path: Path) -> None:
    if not CI and os.environ.get("QDD_DOCKER_E2E") != "1":
        pytest.skip("Docker end-to-end test: set QDD_DOCKER_E2E=1 to run it (always under CI)")
    # the default scenario and clock: a developer's QDD_* settings must not leak in
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("QDD_") or k.startswith("QDD_E2E_") or k == "QDD_DOCKER_E2E"
    }
    env.setdefault("QDD_E2E_PYTHON", sys.executable)  # the viewer step's Foxglove client
    log = tmp_path / "docker-e2e.log"
    with log.open("w") as out:
        try:
            proc = subprocess.run(
                ["bash", str(SCRIPT), "run"],
                check=False,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=REPO,
                timeout=TIMEOUT_S,
            )
        except subprocess.TimeoutExpired:
            pytest.fail(f"scripts/docker-e2e ran over {TIMEOUT_S} s:\n{_tail(log)}")
    text = log.read_text(errors="replace")
    if proc.returncode == EXIT_SKIP and not CI:
        pytest.skip(text.strip().splitlines()[-1])
    assert proc.returncode == 0, f"scripts/docker-e2e exited {proc.returncode}:\n{_tail(log)}"
    assert "docker-e2e: PASSED" in text
    assert "the stopped run's recording is complete" in text
    assert "secured run (mutual TLS, default-deny ACL) passed" in text
    assert "the viewer (profile view) served the run's scene" in text
    assert "a user's node added by an overlay (examples/slip_detector) recorded" in text
    assert '"passed": true' in text


def _tail(log: Path, n: int = 80) -> str:
    return "\n".join(log.read_text(errors="replace").splitlines()[-n:])
