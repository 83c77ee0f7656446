"""``qddhand node MODULE:CLASS``: one node of the user's as a service process (design §3.4)."""

from __future__ import annotations

import argparse

from qddhand.services.errors import ServiceError
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell.log import service_log
from qddhand.services.shell.node_runner import check_node, default_name, load_node_class, node_body


def node_params(pairs: list[str] | None) -> dict[str, str]:
    """``--param NAME=VALUE`` pairs as a dict (ServiceError: one line)."""
    out = {}
    for p in pairs or ():
        name, sep, value = p.partition("=")
        if not sep or not name.strip():
            raise ServiceError(f"--param {p!r}: expected NAME=VALUE")
        out[name.strip()] = value
    return out


def parse_node_command(argv: list[str]) -> argparse.Namespace:
    """A ``qddhand node ...`` command line (from ``node`` on) as its options."""
    parser = argparse.ArgumentParser(prog="qddhand", exit_on_error=False)
    add_command(parser.add_subparsers(dest="command"))
    try:
        return parser.parse_args(argv)
    except (argparse.ArgumentError, SystemExit) as e:
        raise ServiceError(f"bad node command {' '.join(argv)}: {e}") from None


def check_node_command(argv: list[str], env: dict[str, str]) -> str:
    """Check the node a compose service's ``qddhand node ...`` command runs, before any
    process starts: its class found and a node, built connected to nothing with the
    service's environment (NodeContext checks every declaration). Its name; ServiceError."""
    a = parse_node_command(argv)
    cls = load_node_class(a.spec)
    name = cfgmod.check_node_name(a.node_name or default_name(cls))
    cfg = cfgmod.resolve(name, a, env=env)
    check_node(cls, cfg, service_log(name, "error"), node_params(a.param))
    return name


def cmd_node(a: argparse.Namespace) -> int:
    from qddhand.services.shell.runner import run_service

    cls = load_node_class(a.spec)
    name = cfgmod.check_node_name(a.node_name or default_name(cls))
    cfg = cfgmod.resolve(name, a)
    body = node_body(cls, node_params(a.param))
    return run_service(cfg, body)


def add_command(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "node",
        help="run a node of your own (MODULE:CLASS or path/to/file.py:CLASS) in the graph",
        description="Run one node class (a subclass of qddhand.api.Node) as a service "
        "process, with the same drivers, health, deadlines, liveliness and end of session as "
        "the built-in services. SPEC is package.module:Class (on the import path), "
        "path/to/file.py:Class (its directory goes on the import path) or the name of a node "
        "an installed package declares (entry point group qddhand.nodes). In lockstep the node "
        "must be declared in the graph (an x-qddhand block in a compose overlay, `qddhand run "
        "SCENARIO -f compose.yaml -f my.yaml`): physics' start barrier waits for it. In "
        "realtime it may join a running stack. A module that is not found, a class that is "
        "not a node, an undeclared message type or a key the graph does not give it: one "
        "error: line, exit 2.",
    )
    s.add_argument(
        "spec", metavar="SPEC", help="MODULE:CLASS, path/to/file.py:CLASS or an installed node"
    )
    s.add_argument(
        "--name",
        dest="node_name",
        metavar="NAME",
        help="the node's name in the graph: its compose service's (default: the class's "
        "`name`, else its name in snake case: SlipDetector -> slip_detector)",
    )
    s.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="a node parameter (ctx.param(NAME, default)); overrides the graph block's params",
    )
    cfgmod.add_arguments(s)
    s.set_defaults(fn=cmd_node)
