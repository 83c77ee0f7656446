"""Self-describing user messages (issue 27): a user stream's JSON Schema, served by its
publisher, fetched by its readers, and the generic validator and message type it drives.

A user declares a message type with ``proto.message.message`` (``@message("slip_estimate",
version=1)``, first fields ``tick`` and ``t_ns``) and publishes it on a key of its own under
``hand/{id}/`` (``proto.keys.user_stream``), outside the built-in contract. Its publisher
serves the type's schema with :func:`serve_schema`, a queryable on ``keys.schema(hand_id,
suffix)`` = ``hand/{id}/@schema/{suffix}`` (a verbatim chunk: no ``hand/{id}/**``
subscription or query ever matches it, proto/keys.py), answering every query with the JSON
object ``{"name": NAME, "version": VERSION, "schema": json_schema(), "key": suffix}``.

A reader (the recorder, the viewer) asks it once per key with :class:`SchemaClient`:
``ask(key)`` sends the query and returns at once, ``poll()`` (from the reader's own loop,
never blocking) gives the answers: a message type built by :func:`user_type` from a valid
reply, or a refusal: a reply that is not such a JSON object, a name outside
``[a-z][a-z0-9_]{0,63}`` (or a built-in type's), another key, a schema :func:`user_type`
refuses, or no reply within ``SCHEMA_TIMEOUT_S`` (a stream whose queryable is not up yet is
asked again every ``RETRY_S`` until then).

The type of a user stream (:func:`user_type`) validates a payload against its JSON Schema,
with one generic validator compiled from the schema: a msgpack map, ``v`` the declared
version, ``tick`` and ``t_ns`` integers (0 to 2**62, 0 to 2**63-1), every ``required``
field present, no field outside ``properties``, each value of its ``type`` (integer,
number: finite, boolean, string, array with ``items``/``minItems``/``maxItems``, object with
``properties``/``required`` or ``additionalProperties``), within ``minimum``/``maximum``,
``maxLength``, ``enum`` or ``const``. A schema using anything else is refused, so
validation is never silently weaker than the schema says. Every refusal is a
:class:`~qddhand.proto.errors.ProtoError` naming the type and field, as for built-in messages.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import time
from collections.abc import Callable
from types import MappingProxyType
from typing import Any, ClassVar

import msgpack
import zenoh

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError

#: Wall s a reader waits for a user stream's schema before refusing the stream.
SCHEMA_TIMEOUT_S = 2.0
#: Wall s between two queries of a schema nobody answered yet (its queryable not up yet).
RETRY_S = 0.2
#: The largest schema reply accepted, bytes.
MAX_REPLY_BYTES = 65536
#: The largest user message payload accepted, bytes (a built-in message's default).
MAX_PAYLOAD_BYTES = 16384
#: A user type's name (its schema is recorded as ``qddhand.<name>``).
NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
VERSION_KEY = "v"
_REPLY_FIELDS = frozenset({"name", "version", "schema", "key"})
_TICK_MAX = 2**62
_T_NS_MAX = 2**63 - 1
_MAX_DEPTH = 16
_MAX_ENUM = 256
#: Keywords that describe without constraining (ignored by the validator).
_ANNOTATIONS = frozenset({"$schema", "title", "description", "$comment", "default", "examples"})
_KEYWORDS = {
    "integer": {"type", "minimum", "maximum", "enum", "const"},
    "number": {"type", "minimum", "maximum", "enum", "const"},
    "boolean": {"type", "enum", "const"},
    "string": {"type", "maxLength", "minLength", "enum", "const"},
    "array": {"type", "items", "minItems", "maxItems"},
    "object": {
        "type",
        "properties",
        "required",
        "additionalProperties",
        "maxProperties",
    },
    None: {"enum", "const"},
}
#: Names of the built-in message types (a user type may not take one).
BUILTIN_NAMES = frozenset(
    c.NAME
    for c in vars(m).values()
    if isinstance(c, type) and isinstance(getattr(c, "NAME", None), str)
)

Check = Callable[[Any, str], Any]


def _fail(where: str, what: str, value: Any) -> ProtoError:
    shown = repr(value)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return ProtoError(f"{where}: {what} (got {shown})")


def _is_int(v: Any) -> bool:
    return type(v) is int


def _is_number(v: Any) -> bool:
    return (type(v) is int or type(v) is float) and math.isfinite(v)


def _scalar(v: Any) -> bool:
    return type(v) in (int, str, bool) or (type(v) is float and math.isfinite(v))


def _bound(s: dict, name: str, where: str, *, integer: bool = False) -> Any:
    v = s.get(name)
    if v is None:
        return None
    if not (_is_int(v) if integer else _is_number(v)) or (integer and v < 0):
        what = "a non-negative integer" if integer else "a finite number"
        raise ProtoError(f"schema {where}: {name} must be {what} (got {v!r})")
    return v


def _sized(kind: type, what: str, unit: str, lo: int, hi: int | None):
    """The check of a string or an array: its type, then its length in [lo, hi]."""

    def check(v: Any, w: str) -> Any:
        if type(v) is not kind:
            raise _fail(w, f"must be {what}", v)
        if len(v) < lo or (hi is not None and len(v) > hi):
            raise _fail(w, f"must have {lo} to {hi} {unit}", v)
        return v

    return check


def _compile(s: Any, where: str, depth: int = 0) -> Check:
    """The check of one (sub)schema: ``check(value, where) -> value`` or ProtoError."""
    if depth > _MAX_DEPTH:
        raise ProtoError(f"schema {where}: nested deeper than {_MAX_DEPTH} levels")
    if not isinstance(s, dict):
        raise ProtoError(f"schema {where}: must be a JSON object (got {type(s).__name__})")
    t = s.get("type")
    if t not in _KEYWORDS or (t is None and "const" not in s and "enum" not in s):
        raise ProtoError(
            f"schema {where}: type must be one of integer, number, boolean, string, array, "
            f"object (got {t!r})"
        )
    unknown = sorted(set(s) - _KEYWORDS[t] - _ANNOTATIONS)
    if unknown:
        raise ProtoError(f"schema {where}: keyword {unknown[0]!r} is not supported")
    checks: list[Check] = []
    if "const" in s:
        c = s["const"]
        if not _scalar(c):
            raise ProtoError(f"schema {where}: const must be a number, string or boolean")

        def const(v: Any, w: str, c: Any = c) -> Any:
            if type(v) is not type(c) or v != c:
                raise _fail(w, f"must be {c!r}", v)
            return v

        checks.append(const)
    if "enum" in s:
        e = s["enum"]
        if not isinstance(e, list) or not 0 < len(e) <= _MAX_ENUM or not all(map(_scalar, e)):
            raise ProtoError(
                f"schema {where}: enum must be a list of 1 to {_MAX_ENUM} numbers, strings or "
                "booleans"
            )
        allowed = frozenset((type(x), x) for x in e)

        def enum(v: Any, w: str) -> Any:
            if not _scalar(v) or (type(v), v) not in allowed:
                raise _fail(w, f"must be one of {', '.join(map(repr, e))}", v)
            return v

        checks.append(enum)
    if t in {"integer", "number"}:
        lo, hi = _bound(s, "minimum", where), _bound(s, "maximum", where)
        integer = t == "integer"

        def num(v: Any, w: str) -> Any:
            if integer:
                if type(v) is not int:
                    raise _fail(w, "must be an integer", v)
            elif type(v) is float:
                if not math.isfinite(v):
                    raise _fail(w, "must be finite (NaN/inf refused)", v)
            elif type(v) is not int:
                raise _fail(w, "must be a number", v)
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise _fail(w, f"must be within [{lo}, {hi}]", v)
            return v

        checks.append(num)
    elif t == "boolean":

        def boolean(v: Any, w: str) -> Any:
            if type(v) is not bool:
                raise _fail(w, "must be a boolean", v)
            return v

        checks.append(boolean)
    elif t == "string":
        lo = _bound(s, "minLength", where, integer=True) or 0
        hi = _bound(s, "maxLength", where, integer=True)
        checks.append(_sized(str, "a string", "characters", lo, hi))
    elif t == "array":
        if "items" not in s:
            raise ProtoError(f"schema {where}: an array must give its items' schema")
        item = _compile(s["items"], f"{where}[]", depth + 1)
        lo = _bound(s, "minItems", where, integer=True) or 0
        hi = _bound(s, "maxItems", where, integer=True)
        sized = _sized(list, "an array", "items", lo, hi)
        checks.append(lambda v, w: [item(x, f"{w}[{i}]") for i, x in enumerate(sized(v, w))])
    elif t == "object":
        checks.append(_compile_object(s, where, depth))
    if len(checks) == 1:
        return checks[0]

    def every(v: Any, w: str) -> Any:
        for c in checks:
            v = c(v, w)
        return v

    return every


def _compile_object(s: dict, where: str, depth: int) -> Check:
    props = s.get("properties", {})
    if not isinstance(props, dict) or not all(isinstance(k, str) for k in props):
        raise ProtoError(f"schema {where}: properties must be an object of schemas")
    fields = {k: _compile(v, f"{where}.{k}", depth + 1) for k, v in props.items()}
    required = s.get("required", [])
    if not isinstance(required, list) or not all(isinstance(k, str) for k in required):
        raise ProtoError(f"schema {where}: required must be a list of property names")
    if not set(required) <= set(props):
        extra = sorted(set(required) - set(props))
        raise ProtoError(f"schema {where}: required names {extra[0]!r}, not in properties")
    extra_schema = s.get("additionalProperties", False)
    if extra_schema is True:
        raise ProtoError(
            f"schema {where}: additionalProperties must be false or a schema (an open object "
            "is not validated)"
        )
    if extra_schema is not False and props:
        raise ProtoError(f"schema {where}: properties and an additionalProperties schema")
    if extra_schema is not False:
        extra = _compile(extra_schema, f"{where}.*", depth + 1)
    elif not props:
        raise ProtoError(f"schema {where}: an object must give its properties")
    max_props = _bound(s, "maxProperties", where, integer=True)
    need = tuple(required)

    def obj(v: Any, w: str) -> Any:
        if type(v) is not dict:
            raise _fail(w, "must be a map", v)
        if max_props is not None and len(v) > max_props:
            raise _fail(w, f"must have at most {max_props} entries", len(v))
        for k in need:
            if k not in v:
                raise ProtoError(f"{w}.{k}: missing field")
        out = {}
        for k, x in v.items():
            if type(k) is not str:
                raise _fail(w, "keys must be strings", k)
            check = fields.get(k)
            if check is None:
                if extra_schema is False:
                    raise ProtoError(f"{w}.{k}: unknown field")
                check = extra
            out[k] = check(x, f"{w}.{k}")
        return out

    return obj


def _freeze(v: Any) -> Any:
    if type(v) is list:
        return tuple(_freeze(x) for x in v)
    if type(v) is dict:
        return MappingProxyType({k: _freeze(x) for k, x in v.items()})
    return v


class UserMessage:
    """A decoded user message: read-only, its fields as attributes (arrays as tuples, maps
    read-only) and by name (``msg["slip"]``); the interface of a built-in message that the
    recording tools use (``decode``, ``encode``, ``to_dict``, ``to_wire``, ``json_schema``,
    ``NAME``, ``VERSION``). One subclass per user type (:func:`user_type`)."""

    __slots__ = ("_wire",)
    NAME: str = ""
    VERSION: int = 0
    MAX_BYTES = MAX_PAYLOAD_BYTES
    ROWS: tuple[str, ...] = ()
    SCHEMA: ClassVar[dict] = {}
    USER = True
    _check: Check

    def __init__(self, wire: dict) -> None:
        object.__setattr__(self, "_wire", wire)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__} is read-only")

    def __getattr__(self, name: str) -> Any:
        wire = object.__getattribute__(self, "_wire")
        if name == VERSION_KEY or name not in wire:
            raise AttributeError(name)
        return _freeze(wire[name])

    def __getitem__(self, name: str) -> Any:
        if name == VERSION_KEY or name not in self._wire:
            raise KeyError(name)
        return _freeze(self._wire[name])

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other._wire == self._wire  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.encode()))

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items())
        return f"{type(self).__name__}({fields})"

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(k for k in self._wire if k != VERSION_KEY)

    def to_wire(self) -> dict:
        """The map on the wire (``v`` included), as plain dicts and lists."""
        return copy.deepcopy(self._wire)

    def to_dict(self) -> dict:
        """Plain nested dict/list form (JSON-able), without the version key."""
        d = self.to_wire()
        d.pop(VERSION_KEY, None)
        return d

    def encode(self) -> bytes:
        return msgpack.packb(self._wire)

    @classmethod
    def json_schema(cls) -> dict:
        return copy.deepcopy(cls.SCHEMA)

    @classmethod
    def decode(
        cls, payload: bytes | bytearray | memoryview, n_fingers: int | None = None
    ) -> UserMessage:
        """Validate ``payload`` against the type's schema (module docstring); ProtoError
        naming the field otherwise. ``n_fingers``: ignored (a user type has no per-finger
        rows), accepted as every reader passes it."""
        name = f"{cls.__name__}"
        if len(payload) > cls.MAX_BYTES:
            raise ProtoError(f"{name}: payload of {len(payload)} bytes exceeds {cls.MAX_BYTES}")
        try:
            d = msgpack.unpackb(payload, raw=False, strict_map_key=False, use_list=True)
        except Exception as e:  # msgpack raises several unrelated types
            raise ProtoError(f"{name}: not msgpack ({type(e).__name__}: {e})") from None
        if type(d) is not dict:
            raise ProtoError(f"{name}: payload must be a msgpack map (got {type(d).__name__})")
        v = d.get(VERSION_KEY)
        if type(v) is not int or v != cls.VERSION:
            raise ProtoError(
                f"{name}: unsupported schema version {v!r} (this reader: {cls.VERSION})"
            )
        for key, hi in (("tick", _TICK_MAX), ("t_ns", _T_NS_MAX)):
            x = d.get(key)
            if type(x) is not int or not 0 <= x <= hi:
                raise _fail(f"{name}.{key}", f"must be an integer within [0, {hi}]", x)
        return cls(cls._check(d, name))


def user_type(name: str, version: int, schema: Any) -> type[UserMessage]:
    """The message type of a user stream from its declaration (a served or recorded
    schema); ProtoError when the name, the version or the schema is refused (module
    docstring): the schema must be an object type with ``properties`` holding ``tick`` and
    ``t_ns`` (integers) and ``v`` (``const`` the version), all of them ``required``, and no
    ``additionalProperties`` schema (a field outside ``properties`` is refused)."""
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise ProtoError(f"a user type's name must match [a-z][a-z0-9_]{{0,63}} (got {name!r})")
    if name in BUILTIN_NAMES:
        raise ProtoError(f"a user type may not be named {name!r}: a built-in message's name")
    if type(version) is not int or version < 1:
        raise ProtoError(f"{name}: the version must be an integer >= 1 (got {version!r})")
    if not isinstance(schema, dict):
        raise ProtoError(f"{name}: the schema must be a JSON object")
    if schema.get("type") != "object":
        raise ProtoError(f"{name}: the schema must be of type object")
    props, required = schema.get("properties"), schema.get("required")
    if not isinstance(props, dict) or not isinstance(required, list):
        raise ProtoError(f"{name}: the schema must have properties and required")
    if schema.get("additionalProperties", False) is not False:
        raise ProtoError(f"{name}: the schema must refuse additional properties")
    vs = props.get(VERSION_KEY)
    if not isinstance(vs, dict) or type(vs.get("const")) is not int or vs["const"] != version:
        raise ProtoError(f"{name}: properties.v must be {{'const': {version}}}")
    for key in ("tick", "t_ns"):
        if not isinstance(props.get(key), dict) or props[key].get("type") != "integer":
            raise ProtoError(f"{name}: properties.{key} must be an integer")
    missing = [k for k in ("tick", "t_ns", VERSION_KEY) if k not in required]
    if missing:
        raise ProtoError(f"{name}: {missing[0]} must be required")
    try:
        size = len(json.dumps(schema, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise ProtoError(f"{name}: the schema is not JSON ({e})") from None
    if size > MAX_REPLY_BYTES:
        raise ProtoError(f"{name}: schema of {size} bytes exceeds {MAX_REPLY_BYTES}")
    check = _compile(schema, name)
    qual = "".join(p.capitalize() for p in name.split("_")) or name
    return type(
        qual,
        (UserMessage,),
        {
            "__slots__": (),
            "NAME": name,
            "VERSION": version,
            "SCHEMA": copy.deepcopy(schema),
            "_check": staticmethod(check),
            "__module__": __name__,
        },
    )


def is_user_type(cls: Any) -> bool:
    """Whether ``cls`` is a type built by :func:`user_type`."""
    return isinstance(cls, type) and issubclass(cls, UserMessage)


def schema_reply(cls: type, suffix: str) -> bytes:
    """The reply of the schema queryable of ``cls`` on user stream ``suffix`` (JSON)."""
    return json.dumps(
        {"name": cls.NAME, "version": cls.VERSION, "schema": cls.json_schema(), "key": suffix},
        sort_keys=True,
        allow_nan=False,
    ).encode()


def parse_reply(payload: bytes, suffix: str) -> type[UserMessage]:
    """The user type of a schema reply for stream ``suffix``; ProtoError for a bad reply."""
    if len(payload) > MAX_REPLY_BYTES:
        raise ProtoError(f"schema reply of {len(payload)} bytes exceeds {MAX_REPLY_BYTES}")
    try:
        d = json.loads(payload)
    except ValueError as e:
        raise ProtoError(f"schema reply is not JSON ({e})") from None
    if not isinstance(d, dict) or set(d) != _REPLY_FIELDS:
        got = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise ProtoError(
            f"schema reply must be an object with fields key, name, schema, version (got {got})"
        )
    if d["key"] != suffix:
        raise ProtoError(f"schema reply is for key {d['key']!r}, not {suffix!r}")
    return user_type(d["name"], d["version"], d["schema"])


def serve_schema(session: zenoh.Session, hand_id: str, suffix: str, cls: type) -> zenoh.Queryable:
    """Serve the JSON Schema of message type ``cls`` (a ``proto.message.message`` class, or
    a :func:`user_type`) published on user stream ``hand/{hand_id}/{suffix}``: a queryable on
    ``keys.schema(hand_id, suffix)`` answering ``{"name", "version", "schema", "key"}``. The
    caller undeclares it (or closes the session). ProtoError for a suffix of the built-in
    contract (``keys.check_user_suffix``) or a type its readers would refuse."""
    key = keys.schema(hand_id, suffix)
    payload = schema_reply(cls, suffix)
    parse_reply(payload, suffix)  # what its readers would refuse, refused here first

    def answer(query: zenoh.Query) -> None:
        with query:
            query.reply(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    return session.declare_queryable(key, answer)


@dataclasses.dataclass(frozen=True)
class SchemaAnswer:
    """A user stream's schema as :class:`SchemaClient` got it: its type, or None and why."""

    key: str
    msg_type: type[UserMessage] | None
    why: str = ""


@dataclasses.dataclass
class _Asked:
    key: str
    suffix: str
    schema_key: str
    deadline: float
    handle: Any = None
    next_try: float = 0.0
    bad: str = ""


class SchemaClient:
    """Asks user streams' schemas on ``session`` without ever blocking its caller: ``ask``
    sends a query (once per key) and returns, ``poll`` collects the answers (module
    docstring). ``clock``: monotonic seconds (tests)."""

    def __init__(
        self,
        session: zenoh.Session,
        *,
        timeout_s: float = SCHEMA_TIMEOUT_S,
        retry_s: float = RETRY_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.session = session
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        self.clock = clock
        self._asked: dict[str, _Asked] = {}
        self._done: set[str] = set()
        self._answers: list[SchemaAnswer] = []

    @property
    def pending(self) -> int:
        """Keys asked and not answered yet."""
        return len(self._asked)

    def ask(self, key: str) -> bool:
        """Ask the schema of user stream ``key``; False (nothing sent) when it was asked
        before. A key that is no user stream's is refused at the next :meth:`poll`."""
        if key in self._asked or key in self._done:
            return False
        try:
            schema_key = keys.schema_of(key)
        except ProtoError as e:
            self._answer(SchemaAnswer(key, None, str(e)))
            return True
        p = _Asked(key, keys.split(key)[1], schema_key, self.clock() + self.timeout_s)
        self._asked[key] = p
        self._query(p)
        return True

    def _answer(self, a: SchemaAnswer) -> None:
        self._asked.pop(a.key, None)
        self._done.add(a.key)
        self._answers.append(a)

    def _query(self, p: _Asked) -> None:
        left = max(p.deadline - self.clock(), 0.05)
        try:
            p.handle = self.session.get(p.schema_key, zenoh.handlers.FifoChannel(8), timeout=left)
        except zenoh.ZError as e:
            p.handle, p.bad = None, f"cannot query {p.schema_key}: {e}"
            p.next_try = self.clock() + self.retry_s

    def poll(self) -> list[SchemaAnswer]:
        """The answers since the last poll (never blocks)."""
        now = self.clock()
        for p in list(self._asked.values()):
            if p.handle is None and now >= p.next_try:
                self._query(p)
            if p.handle is not None and self._drain(p, now):
                continue
            if now >= p.deadline:
                why = p.bad or (f"no schema served on {p.schema_key} within {self.timeout_s:g} s")
                self._answer(SchemaAnswer(p.key, None, why))
        out, self._answers = self._answers, []
        return out

    def _drain(self, p: _Asked, now: float) -> bool:
        """Read ``p``'s replies; True once it is answered."""
        while True:
            try:
                r = p.handle.try_recv()
            except zenoh.ZError:  # the query is over: every reply in, or timed out
                p.handle = None
                if p.bad:
                    self._answer(SchemaAnswer(p.key, None, f"bad schema reply: {p.bad}"))
                    return True
                p.next_try = now + self.retry_s  # nobody answered: its queryable not up yet?
                return False
            if r is None:
                return False
            if r.ok is None:
                p.bad = f"error reply {r.err.payload.to_bytes()[:200]!r}"
                continue
            try:
                cls = parse_reply(r.ok.payload.to_bytes(), p.suffix)
            except ProtoError as e:
                p.bad = str(e)
                continue
            self._answer(SchemaAnswer(p.key, cls))
            return True
