"""Payloads every decoder of the wire contract must refuse, for fault tests and floods.

Not msgpack, not a message, a wrong version, invalid fields (a string tick, NaN, an absurd
torque, a short array) and one over every ``max_bytes``.
"""

from __future__ import annotations

import msgpack

MALFORMED: tuple[bytes, ...] = (
    b"\xc1",  # never valid msgpack
    b"\x00\x01\x02 not msgpack at all",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"v": 1, "tick": "zero"}),
    msgpack.packb({"v": 99, "tick": 1, "t_ns": 1}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [float("nan"), 0.0]}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [1e30, 0.0]}),
    msgpack.packb({"v": 1, "tick": 1, "t_ns": 1, "finger": 0, "torque_nm": [0.0]}),
    b"\x92" * 70000,  # oversized
)
