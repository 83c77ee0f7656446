"""``qddhand compose``: compose.yaml (or its secure overlay) expanded for N fingers and
several hands, as a file for Docker Compose (:func:`qddhand.services.shell.topology.expand`)."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

import yaml

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.hand_options import add_hand_options, hand_ids
from qddhand.services.errors import ServiceError
from qddhand.services.shell.topology import default_compose_path, expand, read_compose


class _Dumper(yaml.SafeDumper):
    """Every mapping written out in full (no anchors for the services' shared blocks), the
    lists of words (commands, healthchecks) on one line as in compose.yaml."""

    def ignore_aliases(self, data) -> bool:
        return True


def _list(d: yaml.SafeDumper, v: list) -> yaml.Node:
    flat = all(isinstance(x, str | int | float | bool) for x in v)
    return d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=flat)


_Dumper.add_representer(list, _list)


def render(path: Path, fingers: int | None, hands: tuple[str, ...], argv: str) -> str:
    """The expanded file's text: its top-level keys but the ``x-`` blocks (merged into every
    service already), and a header naming the command that made it."""
    doc = read_compose(path)
    out = {k: v for k, v in doc.items() if not str(k).startswith("x-")}
    out["services"] = expand(doc["services"], fingers, hands, path)
    header = (
        f"# Made from {path.name} by: qddhand compose {argv}\n"
        "# Make it again rather than edit it. The services are explained in compose.yaml;\n"
        "# the per-hand variables (QDD_RECORD_PATH_ID, ...) in\n"
        "# docs/how-to/several-hands-and-fingers.md.\n"
    )
    return header + yaml.dump(out, Dumper=_Dumper, sort_keys=False, width=1000)


def _argv(a: argparse.Namespace, hands: tuple[str, ...]) -> str:
    """The options that made the file, as they would be typed."""
    words = [f"--fingers {a.fingers}"] * (a.fingers is not None)
    words += [f"--hand-id {','.join(hands)}"] * bool(hands)
    words += [f"--file {shlex.quote(a.file)}"] * bool(a.file)
    return " ".join(words)


def cmd_compose(a: argparse.Namespace) -> int:
    if a.fingers is not None and not 1 <= a.fingers <= MAX_FINGERS:
        raise ServiceError(f"--fingers {a.fingers}: expected 1 to {MAX_FINGERS}")
    hands = hand_ids(a) if a.hands is not None or a.hand_id is not None else ()
    path = Path(a.file) if a.file else default_compose_path()
    text = render(path, a.fingers, hands, _argv(a, hands))
    if a.output:
        try:
            Path(a.output).write_text(text)
        except OSError as e:
            raise ServiceError(f"cannot write {a.output}: {e.strerror or e}") from None
    else:
        print(text, end="")
    return 0


def add_command(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "compose",
        help="print compose.yaml expanded for N fingers and several hands (Docker Compose)",
        description="compose.yaml describes the two-finger, one-hand stack. This prints the "
        "same stack for --fingers N (foc0..focN-1, and the serial profile's boards, copied "
        "from foc1) and, with --hands / --hand-id, one copy of every service but the router "
        "per hand (NAME-ID, QDD_HAND_ID=ID): what `qddhand run --hands` starts as local "
        "processes. Write it beside compose.yaml (its build context and ./recordings are "
        "relative to the file) and run it with `docker compose -f FILE up`; expand "
        "compose.secure.yaml the same way (--file) and give both with -f. Each hand's "
        "recorder names its recording by its hand id; set QDD_RECORD_PATH_ID (a - in ID as "
        "_) to choose one.",
    )
    s.add_argument(
        "--fingers",
        type=int,
        metavar="N",
        help=f"fingers per hand, 1 to {MAX_FINGERS} (default: the file's, 2)",
    )
    add_hand_options(s, "describe")
    s.add_argument(
        "--file",
        metavar="FILE",
        help="the file to expand (default compose.yaml; compose.secure.yaml for its overlay)",
    )
    s.add_argument("-o", "--output", metavar="OUT", help="write OUT instead of printing")
    s.set_defaults(fn=cmd_compose)
