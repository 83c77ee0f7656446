"""``qddhand certs``: make and check the secured profile's credentials."""

from __future__ import annotations

import argparse
from pathlib import Path

from qddhand.certs import init_certs
from qddhand.graph_command import add_file_option, files_of
from qddhand.hand_model.params import MAX_FINGERS
from qddhand.hand_options import add_hand_options, hand_ids
from qddhand.services.shell.security import acl
from qddhand.services.shell.security.credentials import loose_files
from qddhand.services.shell.topology import load_graph


def _identities(a: argparse.Namespace) -> tuple[str, ...]:
    """Every service's and the operator's identity (compose.yaml's graph and the -f
    overlays', every profile, any finger count) and, with --hands / --hand-id, each hand's
    own (NAME.ID)."""
    graph = load_graph(files_of(a) or None, None, MAX_FINGERS)
    every = acl.identities(graph)
    if a.hands is None and a.hand_id is None:
        return every
    scoped = acl.identities(graph, hand_ids(a))
    return (*every, *(i for i in scoped if i not in every))


def cmd_init(a: argparse.Namespace) -> int:
    hosts = ("localhost", "127.0.0.1", *(a.router_host or ()))
    made = init_certs(a.dir, _identities(a), hosts, force=a.force)
    d = Path(a.dir)
    if made:
        print(f"{d}/: CA and credentials for {', '.join(made)}")
    else:
        print(f"{d}/: every identity already has credentials (--force to make new ones)")
    print(f"router certificate valid for {', '.join(hosts)}")
    print(
        "keys, passwords and users.txt are readable by you only; keep ca.key offline in a "
        "real deployment and never commit or bake this directory into an image"
    )
    return 0


def cmd_check(a: argparse.Namespace) -> int:
    d = Path(a.dir)
    idents = _identities(a)
    missing = [
        f"{i}{ext}"
        for i in idents
        for ext in (".crt", ".key", ".password")
        if not (d / f"{i}{ext}").is_file()
    ]
    missing += [n for n in ("ca.crt", "users.txt") if not (d / n).is_file()]
    loose = loose_files(d) if d.is_dir() else []
    for name in missing:
        print(f"missing: {d / name}")
    for name in loose:
        print(f"readable by others: {d / name}")
    if missing or loose:
        print(f"fix with `qddhand certs init {d}`" + (" --force" if loose else ""))
        return 1
    print(f"{d}/: complete for {', '.join(idents)}")
    return 0


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certs",
        help="create or check the credentials of the secured profile",
        description="Credentials of the secured profile (`qddhand run NAME --profile secure`): "
        "a project CA, and for each identity (every service of compose.yaml, for up to "
        f"{MAX_FINGERS} fingers, and the operator, i.e. the CLI) an EC certificate and key for "
        "mutual TLS and a password for the user/password alternative. With --hands N or "
        "--hand-id A,B: also each hand's own identities, NAME.ID for every service but the "
        "router (coordinator.h1: rights on hand/h1/ only), for a router serving those hands "
        "(`qddhand run --hands`, the router's QDD_ACL_HANDS).",
    )
    cs = p.add_subparsers(dest="certs_command", required=True, metavar="ACTION")
    s = cs.add_parser(
        "init",
        help="create the CA and every identity's credentials in DIR",
        description="Create DIR (mode 0700) with ca.crt/ca.key, NAME.crt/NAME.key/NAME.password "
        "for every identity and the router's users.txt. Secret files are mode 0600. An "
        "existing CA is reused and only missing identities are added, unless --force.",
    )
    s.add_argument("dir", nargs="?", default="certs", help="directory (default certs)")
    s.add_argument(
        "--router-host",
        action="append",
        metavar="NAME_OR_IP",
        help="another host name or IP the router is reached at (repeatable; localhost and "
        "127.0.0.1 are always included)",
    )
    s.add_argument("--force", action="store_true", help="replace the CA and every credential")
    add_hand_options(s, "also make the per-hand identities of")
    add_file_option(s)
    s.set_defaults(fn=cmd_init)
    s = cs.add_parser(
        "check",
        help="check that DIR holds every identity's credentials, privately",
        description="Exit 0 when DIR has every file the secured profile needs and no secret "
        "is readable by other users; else list what is wrong and exit 1.",
    )
    s.add_argument("dir", nargs="?", default="certs", help="directory (default certs)")
    add_hand_options(s, "also check the per-hand identities of")
    add_file_option(s)
    s.set_defaults(fn=cmd_check)
