"""Round trip and JSON Schema of every message type of the wire contract."""

from __future__ import annotations

import importlib.util
import json
import math
from typing import Any

import msgpack
import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from proto_factories import EXAMPLES, example, strategy_for, wire, wire_rows

from qddhand.proto import messages as m
from qddhand.proto.message import VERSION_KEY

BY_NAME = pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
HAS_JSONSCHEMA = importlib.util.find_spec("jsonschema") is not None


def _validate(value: Any, schema: dict, where: str = "$") -> None:
    """A tiny validator for the JSON Schema subset proto emits (used when jsonschema is absent).

    Fails loudly on any keyword it does not know, so the check cannot silently go stale.
    """
    known = {
        "$schema",
        "title",
        "description",
        "type",
        "properties",
        "required",
        "additionalProperties",
        "maxProperties",
        "minimum",
        "maximum",
        "maxLength",
        "enum",
        "const",
        "items",
        "minItems",
        "maxItems",
    }
    assert set(schema) <= known, f"{where}: unknown schema keywords {set(schema) - known}"
    t = schema.get("type")
    if t == "object":
        assert isinstance(value, dict), where
        props = schema.get("properties", {})
        for r in schema.get("required", []):
            assert r in value, f"{where}: missing {r}"
        addl = schema.get("additionalProperties", True)
        for k, v in value.items():
            if k in props:
                _validate(v, props[k], f"{where}.{k}")
            elif addl is False:
                raise AssertionError(f"{where}: additional property {k}")
            elif isinstance(addl, dict):
                _validate(v, addl, f"{where}[{k!r}]")
        if "maxProperties" in schema:
            assert len(value) <= schema["maxProperties"], where
    elif t == "array":
        assert isinstance(value, list), where
        assert len(value) >= schema.get("minItems", 0), where
        assert len(value) <= schema.get("maxItems", math.inf), where
        for i, x in enumerate(value):
            _validate(x, schema["items"], f"{where}[{i}]")
    elif t == "integer":
        assert type(value) is int, where
    elif t == "number":
        assert type(value) in (int, float) and math.isfinite(value), where
    elif t == "boolean":
        assert type(value) is bool, where
    elif t == "string":
        assert type(value) is str, where
        assert len(value) <= schema["maxLength"], where
    else:
        assert t is None, f"{where}: unknown type {t}"
    if "minimum" in schema:
        assert value >= schema["minimum"], where
    if "maximum" in schema:
        assert value <= schema["maximum"], where
    if "enum" in schema:
        assert value in schema["enum"], where
    if "const" in schema:
        assert value == schema["const"] and type(value) is type(schema["const"]), where


def _check_valid(cls: type, payload: bytes) -> None:
    doc = msgpack.unpackb(payload, raw=False)
    schema = cls.json_schema()
    _validate(doc, schema)
    if HAS_JSONSCHEMA:
        import jsonschema

        jsonschema.validate(doc, schema)


@BY_NAME
def test_roundtrip_example(cls: type) -> None:
    x = example(cls)
    payload = x.encode()
    assert isinstance(payload, bytes)
    assert len(payload) <= cls.MAX_BYTES
    y = cls.decode(payload)
    assert y == x
    assert type(y) is cls
    # decoding accepts every buffer type the Zenoh bindings may hand over
    assert cls.decode(bytearray(payload)) == x
    assert cls.decode(memoryview(payload)) == x
    # the wire form is the declared fields plus v
    assert msgpack.unpackb(payload, raw=False) == wire(cls)


@BY_NAME
def test_to_dict_has_no_version_and_is_json(cls: type) -> None:
    x = example(cls)
    d = x.to_dict()
    assert VERSION_KEY not in d
    assert list(d) == [n for n, _ in cls.KINDS]
    assert json.loads(json.dumps(d)) == d
    assert cls.from_mapping({**d, VERSION_KEY: cls.VERSION}) == x


@BY_NAME
def test_json_schema_shape(cls: type) -> None:
    s = cls.json_schema()
    names = [n for n, _ in cls.KINDS]
    assert s["type"] == "object"
    assert s["$schema"].startswith("https://json-schema.org/")
    assert s["title"] == f"qddhand.{cls.NAME}"
    assert s["additionalProperties"] is False
    assert s["required"] == [*names, VERSION_KEY]
    assert set(s["properties"]) == {*names, VERSION_KEY}
    assert s["properties"][VERSION_KEY]["const"] == cls.VERSION
    assert s["description"]
    for n in ("tick", "t_ns"):
        assert s["properties"][n]["type"] == "integer"
        assert s["properties"][n]["minimum"] == 0
    json.dumps(s)  # serialisable as written into MCAP


def test_nested_record_schema() -> None:
    s = m.GroundTruth.json_schema()["properties"]["objects"]
    assert s["type"] == "array"
    assert s["maxItems"] == 32
    rec = s["items"]
    assert rec["type"] == "object"
    assert rec["additionalProperties"] is False
    assert rec["required"] == [n for n, _ in m.ObjectState.KINDS]
    assert VERSION_KEY not in rec["properties"]
    assert "$schema" not in rec


def test_schema_details() -> None:
    props = m.TorqueCommand.json_schema()["properties"]
    assert props["torque_nm"]["minItems"] == props["torque_nm"]["maxItems"] == 2
    assert props["torque_nm"]["items"]["type"] == "number"
    assert "finite" in props["torque_nm"]["items"]["description"]
    assert m.ControlRequest.json_schema()["properties"]["op"]["enum"] == [
        "set_task",
        "set_gains",
        "stop",
        "set_target",
    ]
    fp = m.GroundTruth.json_schema()["properties"]["fingertip_m"]
    assert fp["items"]["minItems"] == fp["items"]["maxItems"] == 2


@BY_NAME
def test_example_validates_against_schema(cls: type) -> None:
    _check_valid(cls, example(cls).encode())


@pytest.mark.skipif(not HAS_JSONSCHEMA, reason="jsonschema not installed (structural check used)")
def test_schemas_are_valid_draft_2020_12() -> None:
    import jsonschema

    for cls in m.ALL_MESSAGES:
        jsonschema.Draft202012Validator.check_schema(cls.json_schema())


@settings(
    max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)
@given(data=st.data())
def test_roundtrip_generated(data: st.DataObject) -> None:
    """Hypothesis-generated instances (every numeric field over its full bound)."""
    cls = data.draw(st.sampled_from(m.ALL_MESSAGES))
    x = data.draw(strategy_for(cls))
    payload = x.encode()
    assert cls.decode(payload) == x
    assert VERSION_KEY not in x.to_dict()
    _check_valid(cls, payload)


def test_numpy_arrays_encode_like_tuples() -> None:
    np = pytest.importorskip("numpy")
    x = m.RotorState(
        tick=1,
        t_ns=1,
        angle_rad=np.array([[0.5, -0.5], [0.0, 1.0]]),
        velocity_rad_s=(np.array([1.0, 2.0]), (np.float64(3.0), 4.0)),
    )
    y = m.RotorState.decode(x.encode())
    assert y.angle_rad == ((0.5, -0.5), (0.0, 1.0))
    assert y.velocity_rad_s == ((1.0, 2.0), (3.0, 4.0))


def test_status_bits_and_event_kinds_are_plain_on_the_wire() -> None:
    assert {s.name: s.value for s in m.Status.__members__.values()} == {
        "OK": 0,
        "CMD_CLAMPED": 1,
        "CMD_REJECTED": 2,
        "WATCHDOG": 4,
        "VOLTAGE_SAT": 8,
        "DERATED": 16,
        "LINK_DOWN": 32,
        "DISARMED": 64,
    }
    assert {k.name: k.value for k in m.EventKind} == {
        "TASK_START": "task_start",
        "PHASE": "phase",
        "CONTROL": "control",
        "FAULT": "fault",
        "STOP": "stop",
        "WATCHDOG": "watchdog",
        "REARMED": "rearmed",
        "GAP": "gap",
        "LINK_UP": "link_up",
    }
    reading = example(m.EncoderReading)
    flagged = msgspec.structs.replace(reading, status=m.Status.CMD_CLAMPED | m.Status.WATCHDOG)
    assert flagged.encode() == msgspec.structs.replace(reading, status=5).encode()
    event = msgspec.structs.replace(example(m.Event), kind=m.EventKind.WATCHDOG)
    assert event.encode() == msgspec.structs.replace(event, kind="watchdog").encode()
    decoded = m.Event.decode(event.encode())
    assert type(decoded.kind) is str and decoded == event
    assert type(m.EncoderReading.decode(flagged.encode()).status) is int


def test_int_is_accepted_for_float_and_becomes_float() -> None:
    d = wire(m.TorqueCommand)
    d["torque_nm"] = [1, -2]
    x = m.TorqueCommand.decode(msgpack.packb(d))
    assert x.torque_nm == (1.0, -2.0)
    assert all(type(v) is float for v in x.torque_nm)


def test_decoded_arrays_are_tuples() -> None:
    x = m.GroundTruth.decode(example(m.GroundTruth).encode())
    assert type(x.fingertip_m) is tuple
    assert all(type(r) is tuple for r in x.fingertip_m)
    assert type(x.objects) is tuple
    assert type(x.objects[0]) is m.ObjectState
    hash(m.RotorState.decode(example(m.RotorState).encode()))


def test_boundaries_are_inclusive() -> None:
    d = wire(m.TorqueCommand)
    d["tick"] = 2**62
    d["t_ns"] = 2**63 - 1
    d["finger"] = m.MAX_FINGERS - 1
    d["torque_nm"] = [1e9, -1e9]
    x = m.TorqueCommand.decode(msgpack.packb(d))
    assert x.tick == 2**62
    assert x.torque_nm == (1e9, -1e9)


def test_max_fingers_agrees_with_the_hand_model() -> None:
    """proto may not import hand_model: its own MAX_FINGERS must be the same number."""
    from qddhand.hand_model import params

    assert m.MAX_FINGERS == params.MAX_FINGERS


def test_two_finger_payloads_are_unchanged() -> None:
    """The per-finger arrays of 1 to MAX_FINGERS rows encode a two-finger message to the
    same bytes as the fixed two-row arrays before them (schema versions stay)."""
    x = example(m.RotorState)
    assert x.encode() == msgpack.packb({**EXAMPLES[m.RotorState], "v": 2})
    assert m.RotorState.decode(x.encode(), n_fingers=2) == x


@pytest.mark.parametrize("cls", [c for c in m.ALL_MESSAGES if c.ROWS], ids=lambda c: c.__name__)
def test_per_finger_arrays_roundtrip_with_one_to_max_rows(cls: type) -> None:
    for n in range(1, m.MAX_FINGERS + 1):
        d = wire_rows(cls, n)
        x = cls.from_mapping(d)
        assert cls.decode(x.encode()) == x
        assert msgpack.unpackb(x.encode(), raw=False) == d
        _check_valid(cls, x.encode())
        props = cls.json_schema()["properties"]
        assert all(
            props[r]["minItems"] == 1 and props[r]["maxItems"] == m.MAX_FINGERS for r in cls.ROWS
        )
