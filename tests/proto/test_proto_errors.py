"""Every kind of bad input is refused with exactly ProtoError, naming the field."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import msgpack
import pytest
from proto_factories import example, wire, wire_rows

from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError


def _refused(cls: type, payload: bytes | bytearray) -> str:
    """Decode ``payload`` and return the ProtoError message (the type must be exact)."""
    with pytest.raises(ProtoError) as ei:
        cls.decode(payload)
    assert type(ei.value) is ProtoError
    msg = str(ei.value)
    assert "\n" not in msg  # one readable log line
    assert msg.startswith(cls.__name__), msg
    return msg


def _set(path: tuple, value: Any) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        node = d
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value

    return mutate


def _del(name: str) -> Callable[[dict], None]:
    return lambda d: d.pop(name)


# (id, class, mutation of the wire dict, text the error must contain)
CASES = [
    ("wrong-type-str", m.TorqueCommand, _set(("torque_nm",), "x"), "TorqueCommand.torque_nm"),
    ("wrong-type-item", m.TorqueCommand, _set(("torque_nm", 0), "x"), "TorqueCommand.torque_nm[0]"),
    ("wrong-type-int-field", m.TorqueCommand, _set(("finger",), "0"), "TorqueCommand.finger"),
    ("wrong-type-none", m.Event, _set(("detail",), None), "Event.detail"),
    ("wrong-type-float-for-int", m.TorqueCommand, _set(("tick",), 1.0), "TorqueCommand.tick"),
    ("missing-field", m.TorqueCommand, _del("arm"), "TorqueCommand.arm"),
    ("missing-tick", m.Health, _del("tick"), "Health.tick"),
    ("unknown-field", m.TorqueCommand, _set(("torque",), [0.0, 0.0]), "TorqueCommand.torque"),
    ("nan", m.TorqueCommand, _set(("torque_nm", 1), math.nan), "TorqueCommand.torque_nm[1]"),
    ("+inf", m.EncoderReading, _set(("bus_current_a",), math.inf), "bus_current_a"),
    (
        "-inf",
        m.EncoderReading,
        _set(("applied_torque_nm", 0), -math.inf),
        "EncoderReading.applied_torque_nm[0]",
    ),
    ("nan-scalar", m.Health, _set(("loop_hz",), math.nan), "Health.loop_hz"),
    ("nan-in-map", m.Verdict, _set(("metrics", "force_n"), math.nan), "Verdict.metrics['force_n']"),
    ("huge-finite", m.TorqueCommand, _set(("torque_nm", 0), 1e10), "TorqueCommand.torque_nm[0]"),
    ("huge-finite-int", m.TorqueCommand, _set(("torque_nm", 1), 10**10), "torque_nm[1]"),
    ("huge-quaternion", m.GroundTruth, _set(("objects", 0, "orientation_xyzw", 3), 2.5), "xyzw[3]"),
    ("int-below-range", m.TorqueCommand, _set(("tick",), -1), "TorqueCommand.tick"),
    ("int-above-range", m.TorqueCommand, _set(("finger",), 8), "TorqueCommand.finger"),
    ("int-over-int64", m.EncoderReading, _set(("counts", 0), 2**63), "EncoderReading.counts[0]"),
    ("negative-counter", m.Health, _set(("rejected",), -1), "Health.rejected"),
    ("array-too-short", m.TorqueCommand, _set(("torque_nm",), [0.0]), "TorqueCommand.torque_nm"),
    ("array-too-long", m.TorqueCommand, _set(("torque_nm",), [0.0] * 3), "TorqueCommand.torque_nm"),
    ("array-is-map", m.TorqueCommand, _set(("torque_nm",), {"a": 1.0}), "TorqueCommand.torque_nm"),
    ("nested-len", m.GroundTruth, _set(("fingertip_m", 1), [0.0]), "GroundTruth.fingertip_m[1]"),
    ("nested-rows", m.GroundTruth, _set(("fingertip_m",), [[0.0, 0.0]]), "GroundTruth.fingertip_m"),
    ("nested-nan", m.CoordinatorState, _set(("k", 0, 1), math.nan), "CoordinatorState.k[0][1]"),
    ("bounded-list-over", m.GroundTruth, _set(("objects",), [{}] * 33), "GroundTruth.objects"),
    ("bool-for-int", m.TorqueCommand, _set(("tick",), True), "TorqueCommand.tick"),
    ("bool-for-int-item", m.EncoderReading, _set(("counts", 1), False), "counts[1]"),
    ("bool-for-float", m.Health, _set(("loop_hz",), True), "Health.loop_hz"),
    ("rotor-row-len", m.RotorState, _set(("angle_rad", 1), [0.0]), "RotorState.angle_rad[1]"),
    ("rotor-nan", m.RotorState, _set(("velocity_rad_s", 0, 1), math.nan), "velocity_rad_s[0][1]"),
    ("bool-for-float-item", m.TorqueCommand, _set(("torque_nm", 0), True), "torque_nm[0]"),
    ("int-for-bool", m.Verdict, _set(("passed",), 1), "Verdict.passed"),
    ("int-for-bool-2", m.ControlReply, _set(("accepted",), 0), "ControlReply.accepted"),
    ("string-too-long", m.Event, _set(("detail",), "x" * 1025), "Event.detail"),
    ("name-too-long", m.Health, _set(("service",), "s" * 65), "Health.service"),
    ("choices", m.ControlRequest, _set(("op",), "explode"), "ControlRequest.op"),
    ("choices-in-array", m.CoordinatorState, _set(("space", 1), "polar"), "space[1]"),
    ("strmap-not-map", m.Health, _set(("sent",), [1, 2]), "Health.sent"),
    ("strmap-value", m.Health, _set(("sent", "encoder"), -3), "Health.sent['encoder']"),
    ("strmap-bytes-key", m.Health, _set(("sent",), {b"enc": 1}), "Health.sent"),
    ("strmap-long-key", m.Health, _set(("sent",), {"k" * 129: 1}), "Health.sent"),
    (
        "strmap-too-many",
        m.Verdict,
        _set(("metrics",), {f"m{i}": 0.0 for i in range(65)}),
        "metrics",
    ),
    (
        "record-wrong-len",
        m.GroundTruth,
        _set(("objects", 0, "position_m"), [0.0, 0.0]),
        "GroundTruth.objects[0].position_m",
    ),
    (
        "record-nan",
        m.GroundTruth,
        _set(("objects", 0, "contact_force_n"), -math.inf),
        "GroundTruth.objects[0].contact_force_n",
    ),
    (
        "record-missing",
        m.GroundTruth,
        lambda d: d["objects"][0].pop("name"),
        "GroundTruth.objects[0].name: missing field",
    ),
    ("record-empty", m.GroundTruth, _set(("objects", 0), {}), "GroundTruth.objects[0]."),
    (
        "record-unknown",
        m.GroundTruth,
        _set(("objects", 0, "colour"), "red"),
        "GroundTruth.objects[0].colour",
    ),
    ("record-not-map", m.GroundTruth, _set(("objects", 0), [1, 2]), "GroundTruth.objects[0]"),
    ("record-name-type", m.GroundTruth, _set(("objects", 0, "name"), 5), "objects[0].name"),
    ("finger-over-max", m.EncoderReading, _set(("finger",), m.MAX_FINGERS), "Reading.finger"),
    ("event-finger-over-max", m.Event, _set(("finger",), m.MAX_FINGERS), "Event.finger"),
    ("control-finger-below", m.ControlRequest, _set(("finger",), -2), "ControlRequest.finger"),
    ("no-finger-row", m.RotorState, _set(("angle_rad",), []), "RotorState.angle_rad"),
    ("rows-over-max", m.GroundTruth, _set(("joint_angle_rad",), [[0.0, 0.0]] * 5), "angle_rad"),
    ("rows-ragged", m.RotorState, _set(("velocity_rad_s",), [[0.0, 0.0]] * 3), "velocity_rad_s"),
    ("rows-ragged-str", m.CoordinatorState, _set(("space",), ["joint"]), "CoordinatorState.space"),
    ("rows-ragged-vec", m.GroundTruth, _set(("finger_contact_force_n",), [1.0] * 3), "contact"),
]


@pytest.mark.parametrize(
    ("cls", "mutate", "expect"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_field_is_refused_naming_it(cls: type, mutate: Callable, expect: str) -> None:
    d = wire(cls)
    mutate(d)
    msg = _refused(cls, msgpack.packb(d))
    assert expect in msg, msg


@pytest.mark.parametrize("cls", [c for c in m.ALL_MESSAGES if c.ROWS], ids=lambda c: c.__name__)
@pytest.mark.parametrize("n", [1, 3, 4])
def test_a_reader_refuses_rows_of_another_hand(cls: type, n: int) -> None:
    """Any 1 to MAX_FINGERS rows decode; a reader whose hand has another finger count
    (``n_fingers``) refuses them, naming the first per-finger field."""
    payload = msgpack.packb(wire_rows(cls, n))
    x = cls.decode(payload)
    assert {len(getattr(x, r)) for r in cls.ROWS} == {n}
    assert cls.decode(payload, n_fingers=n) == x
    msg = _refused_with(cls, payload, n_fingers=2 if n != 2 else 3)
    assert msg.startswith(f"{cls.__name__}.{cls.ROWS[0]}: ") and f"(got {n})" in msg, msg


def _refused_with(cls: type, payload: bytes, **kw: Any) -> str:
    with pytest.raises(ProtoError) as ei:
        cls.decode(payload, **kw)
    return str(ei.value)


def test_a_repeated_key_with_an_invalid_copy_is_refused() -> None:
    good = example(m.TorqueCommand).encode()
    body = good[1:]  # the map's entries after its one-byte header
    repeated = bytes([good[0] + 1]) + msgpack.packb("tick") + msgpack.packb("x") + body
    msg = _refused(m.TorqueCommand, repeated)
    assert "tick" in msg


def test_nested_record_with_version_key_is_refused() -> None:
    d = wire(m.GroundTruth)
    d["objects"][0]["v"] = 1
    msg = _refused(m.GroundTruth, msgpack.packb(d))
    assert "GroundTruth.objects[0].v" in msg


def test_from_mapping_without_version_is_refused() -> None:
    d = wire(m.RotorState)
    del d["v"]
    with pytest.raises(ProtoError):
        m.RotorState.from_mapping(d)


@pytest.mark.parametrize(
    ("version", "shown"),
    [(2, "2"), (0, "0"), ("1", "'1'"), (1.0, "1.0"), (True, "True"), (None, "None")],
    ids=["v=2", "v=0", "v='1'", "v=1.0", "v=True", "v=None"],
)
def test_unknown_version_is_refused(version: Any, shown: str) -> None:
    d = wire(m.TorqueCommand)  # a v1 message
    d["v"] = version
    msg = _refused(m.TorqueCommand, msgpack.packb(d))
    assert "version" in msg
    assert shown in msg


def test_missing_version_is_refused() -> None:
    d = wire(m.RotorState)
    del d["v"]
    msg = _refused(m.RotorState, msgpack.packb(d))
    assert "version None" in msg


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_payload_over_max_bytes_is_refused(cls: type) -> None:
    msg = _refused(cls, b"\x80" + b"\x00" * cls.MAX_BYTES)
    assert "exceeds" in msg
    assert str(cls.MAX_BYTES) in msg


def test_valid_shape_over_max_bytes_is_refused_before_parsing() -> None:
    d = wire(m.Event)
    d["detail"] = "x" * 20000  # also too long, but the size is checked first
    msg = _refused(m.Event, msgpack.packb(d))
    assert "exceeds 16384" in msg


@pytest.mark.parametrize(
    "payload",
    [
        b"\xc1",  # the one never-used msgpack byte
        b"",
        b"\x81",  # map of one entry, truncated
        b"\xa5abc",  # str of 5, truncated
        b"\x92\x01",  # array of 2, truncated
        b"\x82\xa1a\x01",  # map of 2, one pair
        b"\xa2\xff\xfe",  # invalid UTF-8 in a str
        b"\x81\x01\x02",  # int map key (strict_map_key)
        b"\x01\x02",  # trailing data after an int
    ],
    ids=lambda p: p.hex() or "empty",
)
def test_not_msgpack_is_refused(payload: bytes) -> None:
    _refused(m.RotorState, payload)


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_truncated_valid_payload_is_refused(cls: type) -> None:
    payload = example(cls).encode()
    for n in (len(payload) - 1, len(payload) // 2, 1):
        _refused(cls, payload[:n])


@pytest.mark.parametrize(
    "obj",
    [[1, 2, 3], 5, -1, 1.5, "rotor", b"raw", None, True, []],
    ids=["list", "int", "negint", "float", "str", "bin", "nil", "bool", "empty-list"],
)
def test_msgpack_that_is_not_a_map_is_refused(obj: Any) -> None:
    msg = _refused(m.RotorState, msgpack.packb(obj))
    assert "map" in msg


def test_ext_type_is_refused() -> None:
    d = wire(m.RotorState)
    d["finger"] = msgpack.ExtType(5, b"xx")
    _refused(m.RotorState, msgpack.packb(d))


def test_list_of_the_right_fields_is_not_a_message() -> None:
    _refused(m.RotorState, msgpack.packb(list(wire(m.RotorState).values())))


def test_error_value_is_truncated_in_message() -> None:
    d = wire(m.Event)
    d["source"] = "y" * 500
    msg = _refused(m.Event, msgpack.packb(d))
    assert len(msg) < 200
    assert "..." not in msg or msg.count("y") <= 60


def test_proto_error_is_the_package_root() -> None:
    from qddhand import proto

    assert proto.ProtoError is ProtoError
    assert issubclass(ProtoError, Exception)
    assert not issubclass(ProtoError, (ValueError, TypeError, KeyError))
