"""compose.yaml expanded for N fingers and several hands (services.shell.topology.expand): what
`qddhand run` starts and what `qddhand compose` prints are one topology.

Pure: no process but the in-process CLI. `docker compose config` on the printed files is in
test_compose_config.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from compose_env import TOPOLOGY_ENV

from qddhand import cli
from qddhand.launcher import RunOptions, stack_topology
from qddhand.proto import keys
from qddhand.services.errors import ConfigError
from qddhand.services.shell.config import resolve
from qddhand.services.shell.params import hand_params
from qddhand.services.shell.topology import expand, hand_var, load_topology, read_compose

PER_FINGER = ("foc", "board")


def _compose_cli(tmp_path: Path, *args: str) -> Path:
    out = tmp_path / "generated.yaml"
    assert cli.main(["compose", *args, "-o", str(out)]) == 0
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_the_fingers_follow_the_count(n: int) -> None:
    topo = load_topology({}, fingers=n, profiles=("serial",))
    for family in PER_FINGER:
        assert [s for s in topo if s.startswith(family)] == [f"{family}{f}" for f in range(n)]
    for f in range(n):
        foc, board = topo[keys.foc_service(f)], topo[f"board{f}"]
        assert foc.command == ("qddhand", "service", "foc", "--finger", str(f), "--serial", "")
        assert board.command[3:5] == ("--finger", str(f))
        assert board.ready_file == f"/tmp/qddhand-board{f}"
        assert foc.depends_on == board.depends_on == ("router",)
    env = {f"QDD_SERIAL{f}": f"/x/b{f}" for f in range(n)}
    topo = load_topology(env, fingers=n, profiles=("serial",))
    assert [topo[f"board{f}"].ready_file for f in range(n)] == [f"/x/b{f}" for f in range(n)]
    assert [topo[keys.foc_service(f)].command[-1] for f in range(n)] == list(env.values())


def test_two_fingers_is_the_file_as_declared() -> None:
    for profiles in ((), ("serial", "view")):
        assert load_topology(TOPOLOGY_ENV, fingers=2, profiles=profiles) == load_topology(
            TOPOLOGY_ENV, profiles=profiles
        )


def test_a_copied_finger_gets_its_own_name_healthcheck_and_dependants(tmp_path: Path) -> None:
    p = tmp_path / "compose.yaml"
    p.write_text(
        """
services:
  router: {command: [r]}
  foc0: {command: [f, --finger, "0"], depends_on: [router]}
  foc1:
    command: [f, --finger, "1", --serial, "${QDD_SERIAL1:-/dev/foc1}"]
    healthcheck: {test: [CMD, qddhand, health, foc1]}
    depends_on: {router: {condition: service_healthy}}
  watcher: {command: [w], depends_on: {foc0: {}, foc1: {condition: service_healthy}}}
  lister: {command: [l], depends_on: [foc1, router]}
"""
    )
    topo = load_topology({"QDD_SERIAL2": "/dev/x"}, p, fingers=3)
    assert list(topo) == ["router", "foc0", "foc1", "foc2", "watcher", "lister"]
    assert topo["foc2"].command == ("f", "--finger", "2", "--serial", "/dev/x")
    assert set(topo["watcher"].depends_on) == {"foc0", "foc1", "foc2"}
    assert topo["lister"].depends_on == ("foc1", "foc2", "router")
    raw = expand(read_compose(p)["services"], 3, (), p)
    assert raw["foc2"]["healthcheck"]["test"] == ["CMD", "qddhand", "health", "foc2"]
    assert raw["watcher"]["depends_on"]["foc2"] == {"condition": "service_healthy"}
    one = load_topology({}, p, fingers=1)
    assert "foc1" not in one and one["lister"].depends_on == ("router",)
    assert set(one["watcher"].depends_on) == {"foc0"}


@pytest.mark.parametrize(("fingers", "match"), [(0, "at least one finger")])
def test_bad_finger_counts(fingers: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_topology({}, fingers=fingers)


def test_one_copy_per_hand_and_one_router() -> None:
    hands = ("h0", "left-1")
    env = {hand_var("QDD_RECORD_PATH", "left-1"): "/r/left.mcap", "QDD_HAND_ID": "zz"}
    topo = load_topology(env, fingers=3, hands=hands)
    one = load_topology(env, fingers=3)
    assert set(topo) == {"router"} | {f"{n}-{h}" for n in one if n != "router" for h in hands}
    router = topo["router"]
    assert router.command == one["router"].command
    assert router.environment == {
        **one["router"].environment,
        "QDD_HAND_ID": "h0",  # the first hand's key space: its health and healthcheck
        "QDD_ACL_HANDS": "h0,left-1",  # the secure router's ACL serves each hand
    }
    for name, spec in topo.items():
        if name == "router":
            assert spec.hand == ""
            continue
        base, h = name.split("-", 1)
        assert spec.hand == h
        assert spec.command == one[base].command and spec.attach == one[base].attach
        assert spec.depends_on == ("router",)
        assert spec.environment["QDD_HAND_ID"] == h  # not the launcher's QDD_HAND_ID
        path = "/r/left.mcap" if h == "left-1" else ""
        assert spec.environment["QDD_RECORD_PATH"] == path
        mine = ("QDD_HAND_ID", "QDD_RECORD_PATH")
        rest = {k: v for k, v in spec.environment.items() if k not in mine}
        assert rest == {k: v for k, v in one[base].environment.items() if k not in mine}
    assert hand_var("QDD_SERIAL0", "left-1") == "QDD_SERIAL0_left_1"


@pytest.mark.parametrize(
    ("hands", "match"),
    [
        (("h0", "h0"), "must differ"),
        (("a-b", "a_b"), "differ only by"),
        (("h0", "bad/id"), "hand id must match"),
    ],
)
def test_bad_hand_lists(hands: tuple, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_topology({}, hands=hands)


def _launcher_env(hands: tuple[str, ...], n: int) -> dict[str, str]:
    env = {**TOPOLOGY_ENV, "QDD_SERIAL_BOARDS": "true"}
    for h in hands:
        env[hand_var("QDD_RECORD_PATH", h)] = f"/rec/{h}.mcap"
        env |= {hand_var(f"QDD_SERIAL{f}", h): f"/pty/{h}-{f}" for f in range(n)}
    return env


@pytest.mark.parametrize(
    ("args", "hands", "serial"),
    [
        (("--fingers", "3", "--hands", "2"), ("h0", "h1"), False),
        (("--fingers", "3", "--hand-id", "left,right"), ("left", "right"), True),
        (("--fingers", "1"), (), False),
    ],
    ids=["3-fingers-2-hands", "named-hands-serial", "1-finger"],
)
def test_the_generated_file_is_the_launchers_topology(tmp_path, args, hands, serial) -> None:
    """`qddhand compose ARGS`, read back as a topology, is what `qddhand run` starts for a
    three-finger hand (its count from the hand parameters, as the launcher takes it)."""
    path = _compose_cli(tmp_path, *args)
    n = int(args[1])
    if n == 3:
        assert hand_params(resolve("operator", env={"QDD_PARAMS": "three_finger"})).n_fingers == 3
    opts = RunOptions(scenario="press", hands=hands, serial_boards=serial)
    env = _launcher_env(hands or ("h7",), n)
    profiles = ("serial",) * serial
    assert load_topology(env, path, profiles=profiles) == stack_topology(opts, env, n)
    doc = yaml.safe_load(path.read_text())
    assert not [k for k in doc if k.startswith("x-")]
    assert path.read_text().startswith("# Made from compose.yaml by: qddhand compose ")


def test_the_generator_refuses_bad_counts(capsys) -> None:
    assert cli.main(["compose", "--fingers", "5"]) == 2
    assert capsys.readouterr().err.startswith("error: --fingers 5: expected 1 to 4")
    assert cli.main(["compose", "--hands", "3", "--hand-id", "a,b"]) == 2
    assert "--hands 3 but --hand-id lists 2" in capsys.readouterr().err
