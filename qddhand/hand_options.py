"""``--hands N`` / ``--hand-id ID[,ID...]``: the hands a command runs or describes."""

from __future__ import annotations

import argparse

from qddhand.proto.errors import ProtoError
from qddhand.proto.keys import check_hand_id
from qddhand.services.errors import ServiceError


def add_hand_options(s: argparse.ArgumentParser, what: str) -> None:
    """``--hands N`` and ``--hand-id ID[,ID...]``: which hands ``what`` (see hand_ids)."""
    s.add_argument(
        "--hands",
        type=int,
        metavar="N",
        help=f"{what} N hands on one router, ids h0..hN-1 unless --hand-id lists them (default 1)",
    )
    s.add_argument(
        "--hand-id",
        metavar="ID[,ID...]",
        help="hand id, the key prefix (default h0); a comma-separated list: one hand per id "
        "(e.g. left,right; as many as --hands)",
    )


def hand_ids(a: argparse.Namespace) -> tuple[str, ...]:
    """The hand ids of ``--hands`` / ``--hand-id``; ServiceError on a bad combination."""
    if a.hands is not None and a.hands < 1:
        raise ServiceError(f"--hands {a.hands}: expected at least 1")
    if a.hand_id is None:
        return tuple(f"h{i}" for i in range(a.hands or 1))
    ids = tuple(x.strip() for x in a.hand_id.split(","))
    try:
        ids = tuple(map(check_hand_id, ids))
    except ProtoError as e:
        raise ServiceError(f"--hand-id {a.hand_id}: {e}") from None
    if len(set(ids)) != len(ids):
        raise ServiceError(f"--hand-id {a.hand_id}: the ids must differ")
    if a.hands is not None and a.hands != len(ids):
        raise ServiceError(f"--hands {a.hands} but --hand-id lists {len(ids)} id(s)")
    return ids
