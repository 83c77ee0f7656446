"""compose.yaml as Docker Compose reads it and as the local launcher reads it: one topology.

Pure (no Docker, no compose binary): the YAML is read here independently of
services.shell.topology (merge keys resolved by the YAML loader, as Compose does) and compared with
``load_topology``; then the Docker-only parts (host network, init, healthchecks, depends_on,
the recordings volume, the build) are checked against what the launcher and the CLI expect.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from compose_env import TOPOLOGY_ENV

from qddhand import cli
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell.topology import default_compose_path, interpolate, load_topology

REPO = Path(__file__).resolve().parents[2]
COMPOSE = REPO / "compose.yaml"
SERVICES = {"router", "recorder", "physics", "foc0", "foc1", "coordinator"}
# service -> its profile: started only when asked for
OPTIONAL = {"viewer": "view", "board0": "serial", "board1": "serial"}


@pytest.fixture(scope="module")
def doc() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_the_launcher_reads_this_file() -> None:
    assert default_compose_path() == COMPOSE


@pytest.mark.parametrize("env", [{}, TOPOLOGY_ENV], ids=["defaults", "env"])
def test_same_services_commands_environment(doc: dict, env: dict) -> None:
    topo = load_topology(env)
    assert set(doc["services"]) == SERVICES | set(OPTIONAL)
    assert set(topo) == SERVICES
    topo = load_topology(env, profiles=set(OPTIONAL.values()))
    assert set(topo) == SERVICES | set(OPTIONAL)
    for name, s in doc["services"].items():
        spec = topo[name]
        assert s.get("profiles", []) == ([OPTIONAL[name]] if name in OPTIONAL else []), name
        assert spec.attach is (s.get("attach") is not False), name
        assert list(spec.command) == [interpolate(str(c), env) for c in s["command"]], name
        assert spec.command[0] == "qddhand", name
        assert set(spec.environment) == set(s["environment"]), name
        assert spec.environment == {
            k: interpolate(str(v), env) for k, v in s["environment"].items()
        }
        deps = s.get("depends_on") or {}
        assert set(spec.depends_on) == set(deps), name


def test_every_service_shares_one_environment(doc: dict) -> None:
    envs = [s["environment"] for s in doc["services"].values()]
    assert all(e == envs[0] for e in envs)
    topo = load_topology(TOPOLOGY_ENV)
    for spec in topo.values():
        e = spec.environment
        assert e["QDD_SCENARIO"] == "hold"
        assert e["QDD_CLOCK"] == "realtime"
        assert e["QDD_HAND_ID"] == "h7"
        assert e["QDD_CONNECT"] == "tcp/127.0.0.1:9123"
        assert e["QDD_SET"] == "task.k_n_m=[200,200]"


def test_environment_keys_are_service_options(doc: dict) -> None:
    """Every QDD_* variable given to the services is an option they read (no typo)."""
    known = {cfgmod.ENV_PREFIX + o.name.upper() for o in cfgmod.OPTIONS}
    env = next(iter(doc["services"].values()))["environment"]
    assert set(env) <= known, set(env) - known
    # and every value is a ${VAR:-default} (or a literal), so `docker compose up` with no
    # environment at all gives the defaults
    for k, v in env.items():
        for m in re.finditer(r"\$\{([A-Za-z_][A-Za-z0-9_]*)([^}]*)\}", str(v)):
            assert m.group(2).startswith(":-"), (k, v)


def test_commands_and_healthchecks_parse(doc: dict) -> None:
    """What Compose runs is a valid `qddhand` command line (service and health)."""
    parser = cli.build_parser()
    for name, s in doc["services"].items():
        args = parser.parse_args(s["command"][1:])
        assert args.command == "service"
        if name == "viewer":  # publishes nothing, health included: nothing to probe
            assert "healthcheck" not in s
            assert args.name == name
            continue
        hc = s["healthcheck"]["test"]
        assert hc[:4] == ["CMD", "qddhand", "health", name], name
        hargs = parser.parse_args(hc[2:])
        assert hargs.name == name
        instance = args.name + (str(args.finger) if args.finger is not None else "")
        assert instance == name, "the healthcheck must probe the service's own instance name"


def test_docker_runtime_settings(doc: dict) -> None:
    for name, s in doc["services"].items():
        assert s["network_mode"] == "host", name
        assert s["init"] is True, name
        assert s["image"] == "${QDD_IMAGE:-qddhand:latest}", name
        assert "stop_grace_period" in s, name
        if name != "router":
            assert s["depends_on"] == {"router": {"condition": "service_healthy"}}, name
            assert s.get("restart", "no") == "no", name
    router = doc["services"]["router"]
    assert router["restart"] == "unless-stopped"
    # `docker compose up` returns when the run is over, not when the router or viewer stops
    assert router["attach"] is False
    assert doc["services"]["viewer"]["attach"] is False
    assert not router.get("depends_on")


def test_build_is_offline_capable(doc: dict) -> None:
    builds = {n: s["build"] for n, s in doc["services"].items() if "build" in s}
    assert list(builds) == ["router"], "one service builds the image all of them use"
    b = builds["router"]
    assert b["context"] == "."
    assert b["network"] == "host"
    assert b["args"]["BASE_IMAGE"].startswith("${QDD_BASE_IMAGE:-python:3.11")
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "ARG BASE_IMAGE=" in dockerfile
    assert re.search(r"^USER \S+", dockerfile, re.M), "the image must not run as root"


def test_recordings_volume(doc: dict) -> None:
    rec = doc["services"]["recorder"]
    assert rec["user"] == "${QDD_UID:-1000}:${QDD_GID:-1000}"
    (vol,) = rec["volumes"]
    host, target = vol.rsplit(":", 1)
    assert host == "${QDD_RECORDINGS:-./recordings}"
    assert target == rec["environment"]["QDD_RECORD_DIR"] == "/recordings"
    for name, s in doc["services"].items():
        if name != "recorder":
            assert not s.get("volumes"), f"{name} writes nothing to the host"


def test_dockerignore_keeps_secrets_and_clutter_out() -> None:
    lines = [
        ln.strip()
        for ln in (REPO / ".dockerignore").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    assert lines[0] == "*", "allow-list: ignore everything, then let the sources in"
    allowed = {ln[1:].rstrip("/") for ln in lines if ln.startswith("!")}
    assert {"pyproject.toml", "proto", "services", "recorder", "scenarios", "qddhand"} <= allowed
    assert not allowed & {"tests", "recordings", "logs", ".venv", "certs", ".git"}
    for pat in ("**/certs", "**/*.pem", "**/*.key"):
        assert pat in lines
