"""Field kinds of the wire contract: each validates a decoded msgpack value, describes itself
as JSON Schema and as the msgspec type that validates it in C.

A field kind is a small object with ``check(value, where) -> value`` (raises ``ProtoError``
naming ``where``), ``schema() -> dict`` and ``annotation()`` (the ``msgspec`` type with the
same constraints: :mod:`qddhand.proto.message` decodes with it and falls back to ``check`` only to
word a refusal). Validation converts to the canonical Python type (tuples for arrays) so
decoded messages are immutable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from msgspec import Meta

from qddhand.proto.errors import ProtoError

_isfinite = math.isfinite


def _fail(where: str, what: str, value: Any) -> ProtoError:
    shown = repr(value)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return ProtoError(f"{where}: {what} (got {shown})")


@dataclass(frozen=True)
class Int:
    """A signed integer within [lo, hi] (int64 by default)."""

    lo: int = -(2**63)
    hi: int = 2**63 - 1

    def check(self, v: Any, where: str) -> int:
        if type(v) is not int:
            raise _fail(where, "must be an integer", v)
        if not self.lo <= v <= self.hi:
            raise _fail(where, f"must be within [{self.lo}, {self.hi}]", v)
        return v

    def schema(self) -> dict:
        return {"type": "integer", "minimum": self.lo, "maximum": self.hi}

    def annotation(self) -> Any:
        return Annotated[int, Meta(ge=self.lo, le=self.hi)]


@dataclass(frozen=True)
class Float:
    """A finite number (NaN and ±inf are refused) with |v| <= bound."""

    bound: float = 1e12

    def check(self, v: Any, where: str) -> float:
        t = type(v)
        if t is float:
            if _isfinite(v) and -self.bound <= v <= self.bound:
                return v
            raise _fail(where, f"must be finite with magnitude <= {self.bound:g}", v)
        if t is int:
            if -self.bound <= v <= self.bound:
                return float(v)
            raise _fail(where, f"must be finite with magnitude <= {self.bound:g}", v)
        raise _fail(where, "must be a number", v)

    def schema(self) -> dict:
        return {
            "type": "number",
            "minimum": -self.bound,
            "maximum": self.bound,
            "description": "finite (NaN/inf refused)",
        }

    def annotation(self) -> Any:
        return Annotated[float, Meta(ge=-self.bound, le=self.bound)]  # NaN fails both


@dataclass(frozen=True)
class Bool:
    def check(self, v: Any, where: str) -> bool:
        if type(v) is not bool:
            raise _fail(where, "must be a boolean", v)
        return v

    def schema(self) -> dict:
        return {"type": "boolean"}

    def annotation(self) -> Any:
        return bool


@dataclass(frozen=True)
class Str:
    """A UTF-8 string of at most ``max_len`` characters, optionally one of ``choices``."""

    max_len: int = 256
    choices: tuple[str, ...] = ()

    def check(self, v: Any, where: str) -> str:
        if type(v) is not str:
            raise _fail(where, "must be a string", v)
        if len(v) > self.max_len:
            raise _fail(where, f"must have at most {self.max_len} characters", len(v))
        if self.choices and v not in self.choices:
            raise _fail(where, f"must be one of {', '.join(self.choices)}", v)
        return v

    def schema(self) -> dict:
        s: dict = {"type": "string", "maxLength": self.max_len}
        if self.choices:
            s["enum"] = list(self.choices)
        return s

    def annotation(self) -> Any:
        if self.choices:
            return Literal[self.choices]
        return Annotated[str, Meta(max_length=self.max_len)]


@dataclass(frozen=True)
class Array:
    """A fixed-length array (``length``) or bounded list (``min_len`` to ``max_len``) of one
    item kind."""

    item: Any
    length: int | None = None
    max_len: int = 64
    min_len: int = 0

    def check(self, v: Any, where: str) -> tuple:
        if type(v) is not list and type(v) is not tuple:
            raise _fail(where, "must be an array", v)
        n = len(v)
        if self.length is not None and n != self.length:
            raise _fail(where, f"must have exactly {self.length} items", n)
        if n > self.max_len:
            raise _fail(where, f"must have at most {self.max_len} items", n)
        if n < self.min_len:
            raise _fail(where, f"must have at least {self.min_len} items", n)
        check = self.item.check
        if type(self.item) is Float:  # hot path: inline the finite-float test
            bound = self.item.bound
            for x in v:
                if type(x) is not float or not _isfinite(x) or not -bound <= x <= bound:
                    break
            else:
                return tuple(v)
        return tuple(check(x, f"{where}[{i}]") for i, x in enumerate(v))

    def schema(self) -> dict:
        s: dict = {"type": "array", "items": self.item.schema()}
        if self.length is not None:
            s["minItems"] = s["maxItems"] = self.length
        else:
            s["maxItems"] = self.max_len
            if self.min_len:
                s["minItems"] = self.min_len
        return s

    def annotation(self) -> Any:
        item = self.item.annotation()
        if self.length is not None:
            return tuple[(item,) * self.length]
        if self.min_len:
            meta = Meta(min_length=self.min_len, max_length=self.max_len)
            return Annotated[tuple[item, ...], meta]
        return Annotated[tuple[item, ...], Meta(max_length=self.max_len)]


@dataclass(frozen=True)
class StrMap:
    """A map from short string keys to one value kind (e.g. counters per stream)."""

    value: Any
    max_len: int = 64
    key_max_len: int = 128

    def check(self, v: Any, where: str) -> dict:
        if type(v) is not dict:
            raise _fail(where, "must be a map", v)
        if len(v) > self.max_len:
            raise _fail(where, f"must have at most {self.max_len} entries", len(v))
        out = {}
        for k, x in v.items():
            if type(k) is not str or len(k) > self.key_max_len:
                raise _fail(
                    where, f"keys must be strings of at most {self.key_max_len} characters", k
                )
            out[k] = self.value.check(x, f"{where}[{k!r}]")
        return out

    def schema(self) -> dict:
        return {
            "type": "object",
            "additionalProperties": self.value.schema(),
            "maxProperties": self.max_len,
        }

    def annotation(self) -> Any:
        key = Annotated[str, Meta(max_length=self.key_max_len)]
        return Annotated[dict[key, self.value.annotation()], Meta(max_length=self.max_len)]


@dataclass(frozen=True)
class Nested:
    """A nested record declared with :func:`qddhand.proto.message.record`."""

    cls: Any

    def check(self, v: Any, where: str) -> Any:
        if not isinstance(v, Mapping):
            raise _fail(where, "must be a map", v)
        return self.cls.from_mapping(v, where)

    def schema(self) -> dict:
        return self.cls.json_schema(top=False)

    def annotation(self) -> Any:
        return self.cls


def vec(n: int, bound: float = 1e12) -> Array:
    """A fixed-length vector of finite floats."""
    return Array(Float(bound), length=n)
