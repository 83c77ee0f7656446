"""``qddhand graph``: the merged graph of compose files, checked, as text (design §7.1)."""

from __future__ import annotations

import argparse
from pathlib import Path

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.services.errors import ServiceError
from qddhand.services.shell.topology import load_graph


def add_file_option(s: argparse.ArgumentParser) -> None:
    """``-f FILE`` (repeatable): compose files merged in order, as ``docker compose -f``."""
    s.add_argument(
        "-f",
        "--file",
        dest="files",
        action="append",
        metavar="FILE",
        help="compose file; give several to merge them in order as `docker compose -f a -f b` "
        "does (an overlay adds a service, replaces one or drops one with profiles: [off]); "
        "default compose.yaml",
    )


def files_of(a: argparse.Namespace) -> list[Path]:
    """The ``-f`` files, each of which must exist (ServiceError: one line)."""
    files = [Path(f) for f in a.files or ()]
    for f in files:
        if not f.is_file():
            raise ServiceError(f"-f {f}: no such file")
    return files


def cmd_graph(a: argparse.Namespace) -> int:
    if a.fingers is not None and not 1 <= a.fingers <= MAX_FINGERS:
        raise ServiceError(f"--fingers {a.fingers}: expected 1 to {MAX_FINGERS}")
    graph = load_graph(files_of(a) or None, a.profile or (), a.fingers)
    if a.json:  # one line: export QDD_GRAPH="$(qddhand graph -f a -f b --json)"
        print(graph.to_json())
    else:
        print("\n".join(graph.describe()))
    return 0


def add_command(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "graph",
        help="print the graph of compose.yaml (and overlays): nodes, inputs, outputs, publishers",
        description="Merge the compose files (-f, in order, as `docker compose` merges them), "
        "read each service's x-qddhand block and print the graph: every node with its inputs "
        "and outputs (key under hand/ID/ and message type), then every published key with "
        "its publisher and subscribers. An inconsistent graph is refused with one error: "
        "line naming node and key: an input nobody publishes, two publishers of one key, a "
        "type mismatch, an unknown type, a lockstep cycle with no lag. Exit 0 on a "
        "consistent graph, 2 otherwise.",
    )
    add_file_option(s)
    s.add_argument(
        "--profile",
        action="append",
        metavar="NAME",
        help="include the services of this compose profile (view, serial)",
    )
    s.add_argument(
        "--fingers", type=int, metavar="N", help="fingers of the hand (default: the file's, 2)"
    )
    s.add_argument(
        "--json",
        action="store_true",
        help="print the graph as one line of JSON, what the services read from QDD_GRAPH: "
        'export QDD_GRAPH="$(qddhand graph -f compose.yaml -f my.yaml --json)" before `docker '
        "compose -f compose.yaml -f my.yaml up` (lockstep: physics' barrier then knows the "
        "overlay's nodes)",
    )
    s.set_defaults(fn=cmd_graph)
