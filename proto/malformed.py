"""Payloads every decoder of the wire contract must refuse, for fault tests and floods.

Not msgpack, not a message, a wrong version, invalid fields (a string tick, NaN, an absurd
torque, a short array), per-finger arrays of no row, of more rows than MAX_FINGERS or of
different row counts, and one over every ``max_bytes``.
"""

from __future__ import annotations

import msgpack

from qddhand.proto.messages import MAX_FINGERS


def _rotor(angle_rows: int, velocity_rows: int) -> bytes:
    """A rotor state whose per-finger arrays have these row counts."""
    angle, velocity = [[0.0, 0.0]] * angle_rows, [[0.0, 0.0]] * velocity_rows
    return msgpack.packb(
        {"tick": 1, "t_ns": 1, "angle_rad": angle, "velocity_rad_s": velocity, "v": 2}
    )


MALFORMED: tuple[bytes, ...] = (
    b"\xc1",  # never valid msgpack
    b"\x00\x01\x02 not msgpack at all",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"v": 1, "tick": "zero"}),
    msgpack.packb({"v": 99, "tick": 1, "t_ns": 1}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [float("nan"), 0.0]}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [1e30, 0.0]}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [0.0]}),
    msgpack.packb(
        {"v": 1, "tick": 1, "t_ns": 1, "finger": MAX_FINGERS, "torque_nm": [0.0, 0.0], "arm": False}
    ),
    _rotor(0, 0),
    _rotor(MAX_FINGERS + 1, MAX_FINGERS + 1),
    _rotor(3, 2),  # ragged: the per-finger arrays disagree
    b"\x92" * 70000,  # oversized
)
