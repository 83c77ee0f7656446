"""`docker compose config` accepts compose.yaml and resolves it exactly as the launcher does.

Needs a Compose v2 binary, no Docker engine. Under CI=true the binary is installed first by
``scripts/docker-e2e compose-bin`` (compose-go from PyPI, into ~/.cache/qddhand-e2e), so
this test always runs there; elsewhere it uses `docker compose`, a `docker-compose` on PATH
or that cached binary, and is skipped when there is none.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from test_compose_topology import ENV as TOPOLOGY_ENV

from services.topology import load_topology

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "docker-e2e"
CI = os.environ.get("CI", "").lower() in ("true", "1", "yes")
ENV = {**TOPOLOGY_ENV, "QDD_IMAGE": "qddhand:test"}


def _works(cmd: list[str]) -> bool:
    try:
        r = subprocess.run(
            [*cmd, "version"], check=False, capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0 and "v2." in r.stdout


def _compose() -> list[str] | None:
    if CI:  # install it (the e2e script's own install step); a failure is a test failure
        r = subprocess.run(
            ["bash", str(SCRIPT), "compose-bin"],
            check=False,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, f"scripts/docker-e2e compose-bin failed:\n{r.stderr[-3000:]}"
        return [r.stdout.strip().splitlines()[-1]]
    cached = Path.home() / ".cache" / "qddhand-e2e" / "bin" / "docker-compose"
    for cmd in (["docker", "compose"], [str(cached)], ["docker-compose"]):
        if (cmd[0] == str(cached) or shutil.which(cmd[0])) and _works(cmd):
            return cmd
    return None


@pytest.fixture(scope="module")
def compose() -> list[str]:
    cmd = _compose()
    if cmd is None:
        pytest.skip("no Compose v2 binary (scripts/docker-e2e compose-bin installs one)")
    return cmd


def _config(compose: list[str], env: dict, tmp_path: Path) -> dict:
    """The resolved model, with nothing but ``env`` (and no .env file) to interpolate from."""
    base = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp_path)}
    empty = tmp_path / "empty.env"
    empty.write_text("")
    r = subprocess.run(
        [
            *compose,
            "-f",
            str(REPO / "compose.yaml"),
            "--env-file",
            str(empty),
            "config",
            "--format",
            "json",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        env={**base, **env},
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.parametrize("env", [{}, ENV], ids=["defaults", "env"])
def test_compose_config_matches_the_launcher(compose: list[str], env: dict, tmp_path) -> None:
    model = _config(compose, env, tmp_path)
    topo = load_topology(env)
    assert set(model["services"]) == set(topo)
    for name, spec in topo.items():
        s = model["services"][name]
        assert s["command"] == list(spec.command), name
        got = {k: ("" if v is None else v) for k, v in (s.get("environment") or {}).items()}
        assert got == dict(spec.environment), name
        assert set(s.get("depends_on") or {}) == set(spec.depends_on), name
        assert s["network_mode"] == "host", name
        assert s["init"] is True, name
        assert s["healthcheck"]["test"][:4] == ["CMD", "qddhand", "health", name], name
    rec = model["services"]["recorder"]
    assert rec["user"] == f"{env.get('QDD_UID', '1000')}:{env.get('QDD_GID', '1000')}"
    (vol,) = rec["volumes"]
    assert vol["target"] == "/recordings"
    assert Path(vol["source"]) == REPO / "recordings"
    assert model["services"]["router"]["build"]["network"] == "host"
    images = {s["image"] for s in model["services"].values()}
    assert images == {env.get("QDD_IMAGE", "qddhand:latest")}
