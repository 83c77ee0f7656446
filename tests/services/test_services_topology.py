"""services.shell.topology: compose.yaml read as the launcher's topology, with interpolation."""

from __future__ import annotations

from pathlib import Path

import pytest

from qddhand.proto import keys
from qddhand.services.errors import ConfigError
from qddhand.services.shell import topology as t

EXPECTED = {"router", "recorder", "physics", "foc0", "foc1", "coordinator"}


def test_default_compose_path_is_the_repo_file() -> None:
    p = t.default_compose_path()
    assert p.name == "compose.yaml"
    assert p.is_file()


def test_services_and_order() -> None:
    topo = t.load_topology({})
    assert set(topo) == EXPECTED
    order = list(topo)
    assert order[0] == "router"
    for name, spec in topo.items():
        assert spec.name == name
        for dep in spec.depends_on:
            assert order.index(dep) < order.index(name), (name, dep)
    for name in EXPECTED - {"router"}:
        assert topo[name].depends_on == ("router",)
    assert topo["router"].depends_on == ()


def test_the_viewer_is_optional_under_its_profile() -> None:
    assert "viewer" not in t.load_topology({})
    assert "viewer" not in t.load_topology({}, profiles=("other",))
    topo = t.load_topology({"QDD_VIEW_PORT": "9999"}, profiles=("view",))
    assert set(topo) == EXPECTED | {"viewer"}
    v = topo["viewer"]
    assert v.command == ("qddhand", "service", "viewer")
    assert v.depends_on == ("router",)
    assert v.environment["QDD_VIEW_PORT"] == "9999"
    # like the router it runs until stopped: nobody waits for it to end
    assert [n for n, s in topo.items() if not s.attach] == ["router", "viewer"]


def test_commands() -> None:
    topo = t.load_topology({})
    for name, spec in topo.items():
        assert spec.command[:2] == ("qddhand", "service"), name
        assert isinstance(spec.command, tuple)
    assert topo["router"].command == ("qddhand", "service", "router")
    assert topo["physics"].command[2] == "physics"
    for n in (0, 1):
        cmd = topo[keys.foc_service(n)].command
        assert cmd[2] == "foc"
        i = cmd.index("--finger")
        assert cmd[i + 1] == str(n)


def test_environment_defaults() -> None:
    env = t.load_topology({})["physics"].environment
    assert env["QDD_HAND_ID"] == "h0"
    assert env["QDD_SCENARIO"] == "press"
    assert env["QDD_CLOCK"] == "lockstep"
    assert env["QDD_CONNECT"] == "tcp/127.0.0.1:7447"
    assert env["QDD_SET"] == ""
    assert env["QDD_RECORD"] == "true"
    assert env["QDD_RECORD_DIR"] == "/recordings"
    assert all(isinstance(v, str) for v in env.values())
    assert all("$" not in v for v in env.values())


def test_environment_from_env() -> None:
    topo = t.load_topology(
        {"QDD_PORT": "9000", "QDD_SCENARIO": "hold", "QDD_HAND_ID": "h3", "QDD_CLOCK": ""}
    )
    for spec in topo.values():  # every service shares the anchor
        assert spec.environment["QDD_CONNECT"] == "tcp/127.0.0.1:9000"
        assert spec.environment["QDD_SCENARIO"] == "hold"
        assert spec.environment["QDD_HAND_ID"] == "h3"
        assert spec.environment["QDD_CLOCK"] == "lockstep"  # :- treats empty as unset


@pytest.mark.parametrize(
    ("text", "env", "out"),
    [
        ("${A:-d}", {}, "d"),
        ("${A:-d}", {"A": ""}, "d"),
        ("${A:-d}", {"A": "x"}, "x"),
        ("${A-d}", {}, "d"),
        ("${A-d}", {"A": ""}, ""),
        ("${A-d}", {"A": "x"}, "x"),
        ("${A}", {"A": "x"}, "x"),
        ("${A}", {}, ""),
        ("$A", {"A": "x"}, "x"),
        ("$A/b", {"A": "x"}, "x/b"),
        ("$$", {}, "$"),
        ("$$A", {"A": "x"}, "$A"),
        ("$${A}", {"A": "x"}, "${A}"),
        ("a$$b$$", {}, "a$b$"),
        ("${A:-}", {}, ""),
        ("${A:-tcp/1.2.3.4:5}", {}, "tcp/1.2.3.4:5"),
        ("x${A:-1}y${B-2}z", {"B": "b"}, "x1ybz"),
        ("no vars", {"A": "x"}, "no vars"),
        ("$", {}, "$"),
        ("price: 5$", {}, "price: 5$"),
    ],
)
def test_interpolate(text: str, env: dict, out: str) -> None:
    assert t.interpolate(text, env) == out


def _compose(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "compose.yaml"
    p.write_text(text)
    return p


def test_custom_file_order_and_interpolation(tmp_path: Path) -> None:
    p = _compose(
        tmp_path,
        """
services:
  c:
    command: ["run", "c", "$${LITERAL}"]
    depends_on: [b]
  b:
    command: ["run", "${B_ARG-none}"]
    environment: {PORT: "${PORT:-1}", N: 5}
    depends_on: {a: {condition: service_healthy}}
  a:
    command: ["run", "a"]
""",
    )
    topo = t.load_topology({"PORT": "2"}, p)
    assert list(topo) == ["a", "b", "c"]
    assert topo["c"].command == ("run", "c", "${LITERAL}")
    assert topo["b"].command == ("run", "none")
    assert topo["b"].environment == {"PORT": "2", "N": "5"}
    assert topo["a"].environment == {}


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("services: {}\n", "no services"),
        ("name: x\n", "no services"),
        ("- a\n- b\n", "no services"),
        ("services:\n  a: {image: x}\n", "service a needs a command list"),
        ("services:\n  a: {command: 'run a'}\n", "service a needs a command list"),
        (
            "services:\n  a: {command: [x], depends_on: [b]}\n"
            "  b: {command: [y], depends_on: [a]}\n",
            "bad dependency",
        ),
        ("services:\n  a: {command: [x], depends_on: [ghost]}\n", "'ghost'"),
        ("services: [unclosed\n", "cannot read the topology"),
    ],
)
def test_bad_topology(tmp_path: Path, text: str, expect: str) -> None:
    p = _compose(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        t.load_topology({}, p)
    assert expect in str(ei.value)
    assert str(p) in str(ei.value)


def test_missing_topology_file(tmp_path: Path) -> None:
    p = tmp_path / "absent.yaml"
    with pytest.raises(ConfigError, match="cannot read the topology"):
        t.load_topology({}, p)


def test_the_emulated_boards_are_optional_and_made_ready_first() -> None:
    """Profile `serial` (`qddhand run --serial-boards`): a board emulator per finger, whose
    pseudo-terminal link (x-ready-file) its foc bridge opens at start."""
    assert t.load_topology({})["foc0"].command[-2:] == ("--serial", "")  # simulated
    env = {"QDD_SERIAL0": "/x/b0", "QDD_SERIAL1": "/x/b1", "QDD_SERIAL_BOARDS": "true"}
    topo = t.load_topology(env, profiles=("serial",))
    assert {n: s.ready_file for n, s in topo.items() if s.ready_file} == {
        "board0": "/x/b0",
        "board1": "/x/b1",
    }
    for f in (0, 1):
        board, foc = topo[f"board{f}"], topo[keys.foc_service(f)]
        assert board.command == ("qddhand", "service", "board", "--finger", str(f),
                                 "--serial", f"/x/b{f}")  # fmt: skip
        assert foc.command[-2:] == ("--serial", f"/x/b{f}")
        assert board.environment["QDD_SERIAL_BOARDS"] == "true" and board.attach
