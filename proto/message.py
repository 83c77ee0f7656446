"""Declaring wire messages: one class declaration gives encode, validating decode and JSON Schema.

Usage::

    @message("command", version=1)
    class TorqueCommand:
        '''coordinator -> foc: motor torque setpoints.'''
        tick: int = field(TICK)
        t_ns: int = field(T_NS)
        torque_nm: tuple[float, float] = field(vec(2), "motor torque setpoints")

The decorator turns the class into a frozen ``msgspec.Struct`` and adds ``encode()``,
``decode(payload)``, ``to_dict()``, ``from_mapping(m)`` and ``json_schema()``. On the wire a
message is a msgpack map of its fields plus ``v`` (the schema version), last; a decoder
refuses another version, a missing or unknown field, a wrong type, NaN/inf where a finite
number is required, a wrong array length, a payload over ``max_bytes`` and bytes that are
not msgpack — always with :class:`~qddhand.proto.errors.ProtoError`, never anything else.

A message with per-finger arrays names them (``rows=``, kept as ``ROWS``): each holds one row
per finger, and a decoder refuses a message whose arrays disagree on the number of rows, or
(``decode(payload, n_fingers=n)``: a reader whose hand has n fingers) that number is not n.

Two validators come from the one declaration: msgspec decodes and validates a payload in C
(the hot path, docs/design.md §2); only a payload it refuses goes through the field
kinds' own ``check`` (:mod:`qddhand.proto.fields`), which words the refusal, naming the field.
They agree on every payload but one kind: a map with a repeated key, which msgspec refuses
if any copy is invalid while the kinds read the last copy (it is refused, in msgspec's
words). Only fields may be declared in a message class.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import msgpack
import msgspec

from qddhand.proto.errors import ProtoError
from qddhand.proto.fields import Int

#: Schema-version key present in every top-level message.
VERSION_KEY = "v"
TICK = Int(0, 2**62)
T_NS = Int(0, 2**63 - 1)

_unpackb = msgpack.unpackb


def _numpy_to_wire(obj: Any) -> Any:
    """msgspec's hook for what it cannot encode itself: numpy arrays and scalars."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__}")


_encode = msgspec.msgpack.Encoder(enc_hook=_numpy_to_wire).encode
_plain = msgspec.msgpack.Decoder().decode  # untyped: maps and lists
#: What a plain class body holds besides its fields.
_PLAIN_CLASS = {
    "__module__",
    "__qualname__",
    "__doc__",
    "__annotations__",
    "__dict__",
    "__weakref__",
}


def _map_header(n: int) -> bytes:
    """The msgpack header of a map of ``n`` entries."""
    return bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")


def field(kind: Any, doc: str = "") -> Any:
    """Declare a message field of the given kind (:mod:`qddhand.proto.fields`) with a doc line."""
    return dataclasses.field(metadata={"kind": kind, "doc": doc})


def _declare(
    cls: type, name: str, version: int | None, max_bytes: int, rows: tuple[str, ...] = ()
) -> type:
    doc = (cls.__doc__ or "").strip()
    specs = [(n, cls.__dict__[n].metadata) for n in cls.__annotations__]
    kinds = tuple((n, meta["kind"]) for n, meta in specs)
    if version is not None and [n for n, _ in kinds[:2]] != ["tick", "t_ns"]:
        raise TypeError(f"message {name}: the first fields must be tick and t_ns")
    names = frozenset(n for n, _ in kinds)
    allowed = names | {VERSION_KEY} if version is not None else names
    qual = cls.__name__
    struct = msgspec.defstruct(
        qual,
        [(n, k.annotation()) for n, k in kinds],
        module=cls.__module__,
        frozen=True,
        forbid_unknown_fields=True,
    )
    struct.__doc__ = cls.__doc__
    extra = sorted(set(vars(cls)) - {n for n, _ in kinds} - _PLAIN_CLASS)
    if extra:  # defstruct keeps the fields only
        raise TypeError(f"message {name}: only fields may be declared (not {', '.join(extra)})")
    if not names.issuperset(rows):
        raise TypeError(f"message {name}: rows names no field {sorted(set(rows) - names)}")
    fast_decode = None
    if version is not None:  # what msgspec decodes: the fields, then the version, required
        wire = msgspec.defstruct(
            f"{qual}Wire",
            [*((n, k.annotation()) for n, k in kinds), (VERSION_KEY, Literal[version])],
            module=cls.__module__,
            frozen=True,
            forbid_unknown_fields=True,
        )
        fast_decode = msgspec.msgpack.Decoder(wire).decode
    astuple = msgspec.structs.astuple
    # encode(): msgspec writes the map of the fields; the version is appended as a last entry
    n = len(kinds)
    head, head_v = _map_header(n), _map_header(n + 1)
    tail_v = msgpack.packb(VERSION_KEY) + msgpack.packb(version)

    def check_rows(x: Any, where: str, n_fingers: int | None = None) -> Any:
        """``x`` if its per-finger arrays have as many rows each (and ``n_fingers``)."""
        if not rows:
            return x
        first = rows[0]
        n = len(getattr(x, first))
        for r in rows[1:]:
            got = len(getattr(x, r))
            if got != n:
                raise ProtoError(
                    f"{where}.{r}: must have one row per finger, as many as {where}.{first}"
                    f" ({n}) (got {got})"
                )
        if n_fingers is not None and n != n_fingers:
            raise ProtoError(
                f"{where}.{first}: must have one row per finger of this hand ({n_fingers})"
                f" (got {n})"
            )
        return x

    def from_mapping(klass: type, m: Any, where: str = qual) -> Any:
        """Validate a decoded map field by field (the wording of every refusal)."""
        if len(m) != len(allowed) or not allowed.issuperset(m):
            extra = sorted(str(k) for k in m if k not in allowed)
            if extra:
                raise ProtoError(f"{where}.{extra[0]}: unknown field")
            missing = sorted(allowed - set(m))
            raise ProtoError(f"{where}.{missing[0]}: missing field")
        vals = [kind.check(m[n], f"{where}.{n}") for n, kind in kinds]
        return check_rows(klass(*vals), where)

    def decode_by_fields(klass: type, payload: bytes | bytearray | memoryview) -> Any:
        """The field kinds' decoder: what msgspec refused is worded here (and the tests
        check that the two agree on everything else)."""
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

    def decode(
        klass: type, payload: bytes | bytearray | memoryview, n_fingers: int | None = None
    ) -> Any:
        if len(payload) > max_bytes:
            raise ProtoError(f"{qual}: payload of {len(payload)} bytes exceeds {max_bytes}")
        try:
            x = klass(*astuple(fast_decode(payload))[:-1])
        except Exception as e:  # msgspec.ValidationError, DecodeError, or deeper trouble
            why = str(e)
        else:
            return check_rows(x, qual, n_fingers) if rows else x
        decode_by_fields(klass, payload)
        raise ProtoError(f"{qual}: {why}")  # the kinds accepted what msgspec did not

    def to_wire(self: Any) -> dict:
        """The map on the wire, as plain dicts and lists."""
        return _plain(self.encode())

    def encode(self: Any) -> bytes:
        if version is None:
            return _encode(self)
        return head_v + _encode(self)[len(head) :] + tail_v

    def to_dict(self: Any) -> dict:
        """Plain nested dict/list form (JSON-able), without the version key."""
        d = _plain(self.encode())
        d.pop(VERSION_KEY, None)
        return d

    def json_schema(klass: type, top: bool = True) -> dict:
        props = {}
        for n, meta in specs:
            s = dict(meta["kind"].schema())
            if meta["doc"]:
                s["description"] = meta["doc"] + (
                    f" ({s['description']})" if "description" in s else ""
                )
            props[n] = s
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
            if rows:
                out["description"] += (
                    f" {', '.join(rows)}: one row per finger, as many rows in each."
                )
        return out

    cls = struct
    cls.NAME = name
    cls.VERSION = version
    cls.MAX_BYTES = max_bytes
    cls.KINDS = kinds
    cls.ROWS = rows
    cls.from_mapping = classmethod(from_mapping)
    cls.decode = classmethod(decode)
    cls.decode_by_fields = classmethod(decode_by_fields)
    cls.to_wire = to_wire
    cls.encode = encode
    cls.to_dict = to_dict
    cls.json_schema = classmethod(json_schema)
    return cls


def message(name: str, version: int, max_bytes: int = 16384, rows: tuple[str, ...] = ()):
    """Class decorator declaring a top-level wire message (see module docstring); ``rows``:
    its per-finger arrays."""
    return lambda cls: _declare(cls, name, version, max_bytes, rows)


def record(cls: type) -> type:
    """Class decorator declaring a nested record used inside messages (no version, no tick)."""
    return _declare(cls, cls.__name__, None, 0)
