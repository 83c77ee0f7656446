"""Fuzz the validating decoders: whatever arrives, decode succeeds or raises ProtoError."""

from __future__ import annotations

import copy
from typing import Any

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from proto_factories import EXAMPLES, example, wire, wire_rows

from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError

FUZZ = settings(
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
CLASSES = st.sampled_from(m.ALL_MESSAGES)

# Keys that reach deep into validation (real field names) mixed with arbitrary text.
FIELD_NAMES = sorted({n for cls in m.ALL_MESSAGES for n, _ in cls.KINDS} | {"v"})
KEYS = st.sampled_from(FIELD_NAMES) | st.text(max_size=8)

SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()  # includes nan and +-inf
    | st.text(max_size=20)
    | st.binary(max_size=20)
)
OBJECTS = st.recursive(
    SCALARS,
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(KEYS, children, max_size=5)
        | st.dictionaries(st.integers(-5, 5), children, max_size=3)  # non-str map keys
    ),
    max_leaves=25,
)


def _repeats_a_key(payload: bytes) -> bool:
    """Whether some map in ``payload`` has a key twice (the one documented disagreement)."""
    seen = []

    def pairs(items: list) -> dict:
        keys = [k for k, _ in items]
        seen.append(len(set(map(repr, keys))) != len(keys))
        return dict(items)

    try:
        msgpack.unpackb(payload, object_pairs_hook=pairs, strict_map_key=False)
    except Exception:
        return False
    return any(seen)


def _decode_or_refuse(cls: type, payload: bytes) -> Any:
    """The property: a result of ``cls`` or ProtoError; any other exception fails the test.
    The two validators of one declaration agree (msgspec's, and the field kinds' that word
    its refusals): the same value, or both refuse; except that msgspec refuses a map with
    a repeated key of which a copy is invalid (proto.message)."""
    try:
        by_fields = cls.decode_by_fields(payload) if len(payload) <= cls.MAX_BYTES else None
    except ProtoError:
        by_fields = None
    try:
        x = cls.decode(payload)
    except ProtoError:
        assert by_fields is None or _repeats_a_key(payload), f"msgspec refused {by_fields}"
        return None
    assert x == by_fields
    assert type(x) is cls
    # anything accepted is canonical: it re-encodes and decodes to itself
    assert cls.decode(x.encode()) == x
    return x


@FUZZ
@given(payload=st.binary(max_size=300))
def test_random_bytes(payload: bytes) -> None:
    for cls in m.ALL_MESSAGES:
        _decode_or_refuse(cls, payload)


@FUZZ
@given(obj=OBJECTS)
def test_random_msgpack_objects(obj: Any) -> None:
    payload = msgpack.packb(obj)
    for cls in m.ALL_MESSAGES:
        _decode_or_refuse(cls, payload)


@FUZZ
@given(cls=CLASSES, value=OBJECTS, data=st.data())
def test_valid_message_with_one_field_replaced(cls: type, value: Any, data: st.DataObject) -> None:
    """Structure-aware: a valid top-level map with one field set to an arbitrary value."""
    d = wire(cls)
    name = data.draw(st.sampled_from(sorted(d)))
    d[name] = value
    _decode_or_refuse(cls, msgpack.packb(d))


@FUZZ
@given(cls=CLASSES, key=KEYS, value=OBJECTS, drop=st.booleans(), data=st.data())
def test_valid_message_with_keys_added_or_dropped(
    cls: type, key: str, value: Any, drop: bool, data: st.DataObject
) -> None:
    d = wire(cls)
    if drop:
        del d[data.draw(st.sampled_from(sorted(d)))]
    d[key] = value
    _decode_or_refuse(cls, msgpack.packb(d))


def _mutate(payload: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    b = bytearray(payload)
    for op, pos, val in ops:
        if not b:
            break
        i = pos % len(b)
        if op == "flip":
            b[i] ^= 1 << (val % 8)
        elif op == "set":
            b[i] = val
        elif op == "insert":
            b.insert(i, val)
        elif op == "delete":
            del b[i]
        elif op == "truncate":
            del b[i:]
    return bytes(b)


OPS = st.lists(
    st.tuples(
        st.sampled_from(["flip", "set", "insert", "delete", "truncate"]),
        st.integers(0, 10_000),
        st.integers(0, 255),
    ),
    min_size=1,
    max_size=6,
)


@FUZZ
@given(cls=CLASSES, ops=OPS)
def test_mutated_valid_payloads(cls: type, ops: list) -> None:
    payload = _mutate(example(cls).encode(), ops)
    _decode_or_refuse(cls, payload)


@FUZZ
@given(cls=CLASSES, ops=OPS, other=CLASSES)
def test_mutated_payload_decoded_as_another_type(cls: type, ops: list, other: type) -> None:
    payload = _mutate(example(cls).encode(), ops)
    _decode_or_refuse(other, payload)


def test_a_payload_of_one_type_is_refused_by_every_other() -> None:
    for cls in m.ALL_MESSAGES:
        payload = example(cls).encode()
        for other in m.ALL_MESSAGES:
            if other is cls:
                continue
            # identical field sets would make the types interchangeable on the wire
            same = set(EXAMPLES[other]) == set(EXAMPLES[cls])
            if same:
                assert other.decode(payload).to_dict() == copy.deepcopy(EXAMPLES[cls])
            else:
                try:
                    other.decode(payload)
                except ProtoError:
                    continue
                raise AssertionError(f"{other.__name__} accepted a {cls.__name__} payload")


@FUZZ
@given(key=KEYS, value=OBJECTS, drop=st.booleans(), data=st.data())
def test_nested_record_mutated(key: str, value: Any, drop: bool, data: st.DataObject) -> None:
    """Structure-aware, one level down: GroundTruth.objects[i] with a field changed."""
    d = wire(m.GroundTruth)
    d["objects"] = [dict(d["objects"][0], name=f"o{i}") for i in range(3)]
    obj = d["objects"][data.draw(st.integers(0, 2))]
    if drop:
        del obj[data.draw(st.sampled_from(sorted(obj)))]
    obj[key] = value
    _decode_or_refuse(m.GroundTruth, msgpack.packb(d))


ROW_CLASSES = st.sampled_from([c for c in m.ALL_MESSAGES if c.ROWS])


@FUZZ
@given(cls=ROW_CLASSES, data=st.data())
def test_per_finger_arrays_of_any_row_counts(cls: type, data: st.DataObject) -> None:
    """Each per-finger array cut or grown to 0 .. MAX_FINGERS + 2 rows: accepted exactly
    when they all have the same count, 1 to MAX_FINGERS, and then of that many fingers."""
    d = wire_rows(cls, m.MAX_FINGERS + 2)
    counts = [data.draw(st.integers(0, m.MAX_FINGERS + 2)) for _ in cls.ROWS]
    for r, n in zip(cls.ROWS, counts, strict=True):
        d[r] = d[r][:n]
    x = _decode_or_refuse(cls, msgpack.packb(d))
    valid = len(set(counts)) == 1 and 1 <= counts[0] <= m.MAX_FINGERS
    assert (x is not None) is valid, counts
    if valid:
        assert len(getattr(x, cls.ROWS[0])) == counts[0]
