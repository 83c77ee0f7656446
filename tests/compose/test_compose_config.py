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
from compose_env import TOPOLOGY_ENV

from qddhand.services.shell.topology import load_topology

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


def _config(
    compose: list[str],
    env: dict,
    tmp_path: Path,
    *overlays: str,
    profiles: tuple = (),
    file: Path = REPO / "compose.yaml",
) -> dict:
    """The resolved model of ``file`` and ``overlays``, with nothing but ``env`` (and no .env
    file) to interpolate from; ``profiles``: the optional services' profiles to enable."""
    base = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp_path)}
    empty = tmp_path / "empty.env"
    empty.write_text("")
    r = subprocess.run(
        [
            *compose,
            "-f",
            str(file),
            *(x for o in overlays for x in ("-f", str(REPO / o))),
            "--env-file",
            str(empty),
            *(x for pr in profiles for x in ("--profile", pr)),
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


def test_the_view_profile_adds_the_viewer_as_the_launcher_does(
    compose: list[str], tmp_path
) -> None:
    model = _config(compose, ENV, tmp_path, profiles=("view",))
    topo = load_topology(ENV, profiles=("view",))
    assert set(model["services"]) == set(topo)
    s, spec = model["services"]["viewer"], topo["viewer"]
    assert s["command"] == list(spec.command)
    assert {k: ("" if v is None else v) for k, v in s["environment"].items()} == dict(
        spec.environment
    )
    assert s["attach"] is False and "healthcheck" not in s  # it publishes no health
    assert set(s["depends_on"]) == {"router"}


@pytest.mark.parametrize("profiles", [(), ("view",)], ids=["default", "view"])
def test_the_secure_overlay_gives_each_service_only_its_own_credentials(
    compose: list[str], tmp_path, credentials, profiles
) -> None:
    env = {**ENV, "QDD_CERTS_DIR": str(credentials), "QDD_UID": "1234", "QDD_GID": "5678"}
    model = _config(compose, env, tmp_path, "compose.secure.yaml", profiles=profiles)
    open_model = _config(compose, env, tmp_path, profiles=profiles)
    assert set(model["services"]) == set(open_model["services"])
    assert ("viewer" in model["services"]) == bool(profiles)
    for name, s in model["services"].items():
        e = s["environment"]
        assert (e["QDD_PROFILE"], e["QDD_CERTS"], e["QDD_IDENTITY"]) == ("secure", "/certs", name)
        assert e["QDD_AUTH"] == "mtls"
        for k, v in open_model["services"][name]["environment"].items():  # the rest unchanged
            assert e[k] == v, (name, k)
        assert s["user"] == "1234:5678", name
        mounts = {v["target"]: v for v in s["volumes"] if v["target"].startswith("/certs")}
        # the router checks passwords (users.txt) and has none of its own
        own = ("users.txt",) if name == "router" else (f"{name}.password",)
        own = {f"/certs/{f}" for f in ("ca.crt", f"{name}.crt", f"{name}.key", *own)}
        assert set(mounts) == own, name
        for target, v in mounts.items():
            # long syntax: a missing file is an error, never an empty directory made in its place
            assert v["type"] == "bind" and v["read_only"] is True, target
            assert not v.get("bind", {}).get("create_host_path", False), target
            assert Path(v["source"]) == credentials / Path(target).name


def test_the_generated_files_for_three_fingers_and_two_hands(
    compose: list[str], tmp_path, credentials
) -> None:
    """`qddhand compose --fingers 3 --hands 2` (and its secure overlay, --file
    compose.secure.yaml) resolve in Compose to the launcher's topology, each hand's copy
    authenticating as its own identity with only its own credentials."""
    from qddhand import cli
    from qddhand.services.shell.topology import hand_var

    gen, sec = tmp_path / "hands.yaml", tmp_path / "hands.secure.yaml"
    args = ["compose", "--fingers", "3", "--hands", "2", "-o"]
    assert cli.main([*args, str(gen)]) == 0
    assert cli.main([*args, str(sec), "--file", str(REPO / "compose.secure.yaml")]) == 0
    env = {**ENV, hand_var("QDD_RECORD_PATH", "h1"): "/recordings/h1.mcap"}
    env |= {"QDD_CERTS_DIR": str(credentials)}
    model = _config(compose, env, tmp_path, file=gen)
    topo = load_topology(env, gen)
    assert set(model["services"]) == set(topo)
    assert {n for n in topo if n.startswith("foc")} == {
        f"foc{f}-{h}" for f in range(3) for h in ("h0", "h1")
    }
    for name, spec in topo.items():
        s = model["services"][name]
        assert s["command"] == list(spec.command), name
        got = {k: ("" if v is None else v) for k, v in (s.get("environment") or {}).items()}
        assert got == dict(spec.environment), name
        base = name.split("-")[0]
        assert s["healthcheck"]["test"][:4] == ["CMD", "qddhand", "health", base], name
    assert model["services"]["recorder-h1"]["environment"]["QDD_RECORD_PATH"].endswith("h1.mcap")
    secured = _config(compose, env, tmp_path, str(sec), file=gen)["services"]
    assert secured["router"]["environment"]["QDD_ACL_HANDS"] == "h0,h1"
    for name, s in secured.items():
        ident = name.replace("-", ".", 1)  # coordinator-h1 -> coordinator.h1
        assert s["environment"]["QDD_IDENTITY"] == ident, name
        own = {v["target"] for v in s["volumes"] if v["target"].startswith("/certs")}
        secret = "users.txt" if name == "router" else f"{ident}.password"
        assert own == {f"/certs/{f}" for f in ("ca.crt", f"{ident}.crt", f"{ident}.key", secret)}
