"""Declaring wire messages: one class declaration gives encode, validating decode and JSON Schema.

Usage::

    @message("rotor", version=1)
    class RotorState:
        '''physics -> foc: the rotor state of one finger's two motors.'''
        tick: int = field(TICK)
        t_ns: int = field(T_NS)
        angle_rad: tuple[float, float] = field(vec(2), "rotor angles")

The decorator turns the class into a frozen, slotted dataclass and adds ``encode()``,
``decode(payload)``, ``to_dict()``, ``from_mapping(m)`` and ``json_schema()``. On the wire a
message is a msgpack map of its fields plus ``v`` (the schema version); a decoder refuses
another version, a missing or unknown field, a wrong type, NaN/inf where a finite number is
required, a wrong array length, a payload over ``max_bytes`` and bytes that are not msgpack —
always with :class:`~proto.errors.ProtoError`, never anything else.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import msgpack

from proto.errors import ProtoError
from proto.fields import Bool, Float, Int, Str

#: Schema-version key present in every top-level message.
VERSION_KEY = "v"
TICK = Int(0, 2**62)
T_NS = Int(0, 2**63 - 1)

_unpackb = msgpack.unpackb
_packb = msgpack.packb


def field(kind: Any, doc: str = "") -> Any:
    """Declare a message field of the given kind (see :mod:`proto.fields`) with a doc line."""
    return dataclasses.field(metadata={"kind": kind, "doc": doc})


def _to_wire(v: Any) -> Any:
    if hasattr(v, "to_wire"):
        return v.to_wire()
    if hasattr(v, "tolist"):  # numpy arrays and scalars
        return v.tolist()
    if type(v) is tuple or type(v) is list:
        return [_to_wire(x) for x in v]
    return v


def _declare(cls: type, name: str, version: int | None, max_bytes: int) -> type:
    doc = (cls.__doc__ or "").strip()
    cls = dataclasses.dataclass(frozen=True, slots=True)(cls)
    kinds = tuple((f.name, f.metadata["kind"]) for f in dataclasses.fields(cls))
    if version is not None and [n for n, _ in kinds[:2]] != ["tick", "t_ns"]:
        raise TypeError(f"message {name}: the first fields must be tick and t_ns")
    names = frozenset(n for n, _ in kinds)
    # Scalars pack as they are; only arrays (maybe numpy) and records need converting.
    convert = tuple((n, not isinstance(k, (Int, Float, Bool, Str))) for n, k in kinds)
    qual = cls.__name__

    allowed = names | {VERSION_KEY} if version is not None else names

    def from_mapping(klass: type, m: Any, where: str = qual) -> Any:
        if len(m) != len(allowed) or not allowed.issuperset(m):
            extra = sorted(str(k) for k in m if k not in allowed)
            if extra:
                raise ProtoError(f"{where}.{extra[0]}: unknown field")
            missing = sorted(allowed - set(m))
            raise ProtoError(f"{where}.{missing[0]}: missing field")
        vals = [kind.check(m[n], f"{where}.{n}") for n, kind in kinds]
        return klass(*vals)

    def decode(klass: type, payload: bytes | bytearray | memoryview) -> Any:
        if len(payload) > max_bytes:
            raise ProtoError(f"{qual}: payload of {len(payload)} bytes exceeds {max_bytes}")
        try:
            m = _unpackb(payload, raw=False, strict_map_key=True, use_list=True)
        except Exception as e:  # msgpack raises several unrelated types
            raise ProtoError(f"{qual}: not msgpack ({type(e).__name__}: {e})") from None
        if type(m) is not dict:
            raise ProtoError(f"{qual}: payload must be a msgpack map (got {type(m).__name__})")
        v = m.get(VERSION_KEY)
        if v != version or type(v) is not int:
            raise ProtoError(f"{qual}: unsupported schema version {v!r} (this reader: {version})")
        return from_mapping(klass, m)

    def to_wire(self: Any) -> dict:
        d = {n: _to_wire(getattr(self, n)) if c else getattr(self, n) for n, c in convert}
        if version is not None:
            d[VERSION_KEY] = version
        return d

    def encode(self: Any) -> bytes:
        return _packb(self.to_wire())

    def to_dict(self: Any) -> dict:
        """Plain nested dict/list form (JSON-able), without the version key."""
        d = self.to_wire()
        d.pop(VERSION_KEY, None)
        return d

    def json_schema(klass: type, top: bool = True) -> dict:
        props = {}
        for f in dataclasses.fields(klass):
            s = dict(f.metadata["kind"].schema())
            if f.metadata["doc"]:
                s["description"] = f.metadata["doc"] + (
                    f" ({s['description']})" if "description" in s else ""
                )
            props[f.name] = s
        required = [n for n, _ in kinds]
        if version is not None and top:
            props[VERSION_KEY] = {"const": version, "description": "schema version"}
            required.append(VERSION_KEY)
        out: dict = {
            "title": f"qddhand.{name}" if top else qual,
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": False,
        }
        if top:
            out = {"$schema": "https://json-schema.org/draft/2020-12/schema", **out}
            out["description"] = doc
        return out

    cls.NAME = name
    cls.VERSION = version
    cls.MAX_BYTES = max_bytes
    cls.KINDS = kinds
    cls.from_mapping = classmethod(from_mapping)
    cls.decode = classmethod(decode)
    cls.to_wire = to_wire
    cls.encode = encode
    cls.to_dict = to_dict
    cls.json_schema = classmethod(json_schema)
    return cls


def message(name: str, version: int, max_bytes: int = 16384):
    """Class decorator declaring a top-level wire message (see module docstring)."""
    return lambda cls: _declare(cls, name, version, max_bytes)


def record(cls: type) -> type:
    """Class decorator declaring a nested record used inside messages (no version, no tick)."""
    return _declare(cls, cls.__name__, None, 0)
