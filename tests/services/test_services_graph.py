"""The graph of compose.yaml's x-qddhand blocks (services.shell.graph) and overlays merged as
``docker compose -f a -f b`` merges them (services.shell.topology.read_compose)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from helpers import REPO

from qddhand.services.errors import ConfigError
from qddhand.services.shell.graph import Graph, parse_node
from qddhand.services.shell.topology import (
    finger_families,
    load_graph,
    load_topology,
    read_compose,
    service_graph,
)

BASE = REPO / "compose.yaml"


def _overlay(tmp_path: Path, text: str, name: str = "my.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _refusal(services: dict) -> str:
    with pytest.raises(ConfigError) as ei:
        Graph.from_services(services).check()
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def _node(**block) -> dict:
    return {"command": ["x"], "x-qddhand": block}


PUB = _node(outputs={"a/b": "encoder"})


def test_compose_yamls_graph_is_the_stack():
    g = service_graph("", (), 2)
    assert list(g.nodes) == ["recorder", "physics", "foc0", "foc1", "coordinator"]
    assert g.barrier == ["physics", "foc0", "foc1", "coordinator"]
    assert g.clock == "physics" and g.recorders == ["recorder"]
    assert g.sources("finger/*/command", (0, 1)) == {0: "coordinator", 1: "coordinator"}
    assert g.sources("finger/*/encoder", (0, 1)) == {0: "foc0", 1: "foc1"}
    assert g.publisher("rotor") == "physics"
    text = "\n".join(g.describe())
    assert "finger/*/command  coordinator -> foc0, foc1" in text
    assert "rotor  physics -> foc0, foc1" in text
    # the serial profile's boards report on their own key, physics reads them then
    serial = service_graph("", ("serial",), 3)
    assert serial.sources("finger/*/board", (0, 1, 2)) == {f: f"board{f}" for f in range(3)}


def test_the_json_the_services_read_is_the_graph():
    g = load_graph(fingers=3)
    again = Graph.from_json(g.to_json())
    assert again.to_json() == g.to_json()
    assert again.nodes["foc2"].inputs == g.nodes["foc2"].inputs
    with pytest.raises(ConfigError, match="QDD_GRAPH"):
        Graph.from_json("[{}]")


@pytest.mark.parametrize(
    ("services", "words"),
    [
        ({"s": _node(inputs={"a/b": "encoder"})}, ("node s", "input a/b", "no node publishes")),
        ({"p": PUB, "q": PUB}, ("node q", "output a/b", "p publishes it too")),
        (
            {"p": PUB, "s": _node(inputs={"a/*": "command"})},
            ("node s", "input a/*", "type command", "p publishes a/b as encoder"),
        ),
        ({"p": _node(outputs={"rotor": "truth"})}, ("node p", "output rotor", "is rotor")),
        ({"s": _node(inputs={"a/b": "nosuch"})}, ("node s", "input a/b", "unknown message type")),
        (
            {
                "p": _node(barrier=True, inputs={"x": "encoder"}, outputs={"y": "encoder"}),
                "q": _node(barrier=True, inputs={"y": "encoder"}, outputs={"x": "encoder"}),
            },
            ("lockstep cycle with no lag",),
        ),
    ],
)
def test_an_inconsistent_graph_is_refused_naming_node_and_key(services, words):
    msg = _refusal(services)
    for w in words:
        assert w in msg, (w, msg)


def test_a_lag_or_a_lead_breaks_a_lockstep_cycle():
    Graph.from_services(
        {
            "p": _node(barrier=True, inputs={"x": "encoder"}, outputs={"y": "encoder"}),
            "q": _node(
                barrier=True, inputs={"y": {"type": "encoder", "lag": 1}}, outputs={"x": "encoder"}
            ),
        }
    ).check()
    # the built-in loop: physics -> foc -> physics closes through rotor's lead
    service_graph("", (), 4).check()


@pytest.mark.parametrize(
    ("block", "where"),
    [
        ({"barier": True}, "x-qddhand.barier: unknown field"),
        ({"inputs": ["a"]}, "x-qddhand.inputs: must be a mapping"),
        ({"inputs": {"a": {"tipe": "x"}}}, "x-qddhand.inputs.a: needs a message type"),
        ({"inputs": {"a": {"type": "x", "lagg": 1}}}, "x-qddhand.inputs.a.lagg: unknown field"),
        ({"inputs": {"a": {"type": "x", "lag": -1}}}, "x-qddhand.inputs.a.lag: must be an integer"),
        ({"outputs": {"a": {"type": "x", "lag": 1}}}, "lag is an input's"),
        ({"outputs": {"finger/{finger}/x": "x"}}, "{finger} in a key needs the block's finger"),
        ({"sched": "fast"}, "x-qddhand.sched: must be one of loop, background"),
        ({"finger": 9}, "x-qddhand.finger: must be 0 to 3"),
        ({"barrier": "yes"}, "x-qddhand.barrier: must be true or false"),
        ({"params": {"k": [1]}}, "x-qddhand.params: must be a mapping"),
        ("on", "x-qddhand: must be a mapping"),
    ],
)
def test_a_bad_block_names_its_path_in_the_file(block, where):
    with pytest.raises(ConfigError) as ei:
        parse_node("slip", block, "my.yaml")
    assert str(ei.value).startswith("my.yaml: services.slip.") and where in str(ei.value)


def test_an_overlay_adds_replaces_and_drops_services(tmp_path):
    (tmp_path / "sub").mkdir()
    over = _overlay(
        tmp_path,
        """
services:
  coordinator: { profiles: [off] }        # dropped
  physics:                                # merged: its command replaced, its block kept
    command: [qddhand, service, physics, --log-level, debug]
  ctl:                                    # added; as in Compose the path is the
    extends: { file: base.yaml, service: coordinator }  # project's: the first file's dir
    profiles: !reset []
    x-qddhand: !override
      barrier: true
      inputs: { finger/*/encoder: encoder }
      outputs: { finger/*/command: command, coordinator/state: state }
""",
        name="sub/my.yaml",
    )
    (tmp_path / "base.yaml").write_text(BASE.read_text())
    files = [tmp_path / "base.yaml", over]
    topo = load_topology({}, files)
    assert "coordinator" not in topo and "ctl" in topo
    assert topo["physics"].command[-2:] == ("--log-level", "debug")
    assert topo["ctl"].command == ("qddhand", "service", "coordinator")  # from extends
    g = load_graph(files, fingers=2)
    assert g.sources("finger/*/command", (0, 1)) == {0: "ctl", 1: "ctl"}
    assert g.barrier == ["physics", "foc0", "foc1", "ctl"]
    assert g.nodes["physics"].clock  # the block merged, not replaced


def test_merge_rules_are_composes(tmp_path):
    a = _overlay(
        tmp_path,
        "services:\n  s:\n    command: [a]\n    volumes: [x]\n    environment: {A: '1', B: '2'}\n",
        "a.yaml",
    )
    b = _overlay(
        tmp_path,
        "services:\n  s:\n    command: [b]\n    volumes: [y, x]\n"
        "    environment: {B: !reset null, C: '3'}\n",
        "b.yaml",
    )
    s = read_compose([a, b])["services"]["s"]
    assert s["command"] == ["b"]  # replaced
    assert s["volumes"] == ["x", "y"]  # appended, no repeats
    assert s["environment"] == {"A": "1", "C": "3"}  # merged, B reset


def test_an_extends_that_names_no_service_is_refused(tmp_path):
    p = _overlay(tmp_path, "services:\n  s:\n    extends: { service: ghost }\n")
    with pytest.raises(ConfigError, match="no service ghost"):
        read_compose(p)


def test_no_built_in_service_name_is_written_where_the_graph_answers():
    """The modules that once listed the stack's services by hand now ask the graph: none of
    them spells a built-in service's name as a string any more."""
    names = {"physics", "coordinator", "recorder", "foc0", "foc1"}
    modules = [
        "services/physics/service.py",
        "services/foc/service.py",
        "services/foc/bridge.py",
        "services/foc/emulator.py",
        "services/coordinator/service.py",
        "services/shell/drivers.py",
        "services/shell/config.py",
        "services/shell/deadlines.py",
        "services/shell/security/acl.py",
        "recorder/service.py",
        "qddhand/status.py",
    ]
    for path in modules:
        tree = ast.parse((REPO / path).read_text())
        docs = {
            id(n.body[0].value)
            for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef | ast.ClassDef | ast.Module | ast.AsyncFunctionDef)
            and n.body
            and isinstance(n.body[0], ast.Expr)
        }
        found = {
            n.value
            for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and id(n) not in docs and n.value in names
        }
        assert not found, (path, found)


def test_the_per_finger_families_are_the_blocks_that_name_a_finger():
    """compose.yaml's per-finger services are foc and board because their blocks name a
    finger, not by a list in the code; an overlay without blocks (compose.secure.yaml) has
    compose.yaml's."""
    assert finger_families(read_compose(BASE)["services"]) == ("foc", "board")
    secure = read_compose(REPO / "compose.secure.yaml")["services"]
    assert finger_families(secure) == ("foc", "board")
    mine = {"tip0": {"x-qddhand": {"finger": 0}}, "planner": {"x-qddhand": {}}}
    assert finger_families(mine) == ("tip",)


def test_a_nodes_readers_are_the_lockstep_nodes_that_read_its_outputs():
    """What a lockstep loop waits to see before its first tick (drivers, beside the
    recorder): the barrier nodes with an input its outputs publish."""
    g = service_graph("", (), 2)
    assert g.readers("physics") == ["foc0", "foc1"]
    assert g.readers("foc1") == ["physics", "coordinator"]
    assert g.readers("coordinator") == ["foc0", "foc1"]
    assert g.readers("recorder") == [] and g.readers("nobody") == []
