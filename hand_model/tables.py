"""Validation of plain tables: parsed TOML, ``--set`` overrides, control parameters.

Each function returns the checked value or raises :class:`TableError` whose message starts
with the value's dotted path, e.g. ``task.ramp_s must be a number (got [1])``. Booleans are
not numbers; numbers are finite. Pure: no I/O.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from typing import Any

from qddhand.hand_model.errors import TableError


def _within(
    x: float, path: str, minimum: float | None, maximum: float | None, positive: bool
) -> None:
    if positive and x <= 0:
        raise TableError(f"{path} must be > 0 (got {x})")
    if minimum is not None and x < minimum:
        raise TableError(f"{path} must be >= {minimum:g} (got {x})")
    if maximum is not None and x > maximum:
        raise TableError(f"{path} must be <= {maximum:g} (got {x})")


def number(
    value: object,
    path: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    positive: bool = False,
) -> float:
    """A finite number as a float, within [minimum, maximum]; > 0 when ``positive``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TableError(f"{path} must be a number (got {value!r})")
    if not math.isfinite(value):
        raise TableError(f"{path} must be finite (got {value!r})")
    x = float(value)
    _within(x, path, minimum, maximum, positive)
    return x


def integer(
    value: object,
    path: str,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    whole_floats: bool = False,
) -> int:
    """An integer within [minimum, maximum]; ``whole_floats`` also takes 1.0 for 1 (from a
    map of numbers only, such as a control request's parameters)."""
    if whole_floats and isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise TableError(f"{path} must be an integer (got {value!r})")
    _within(value, path, minimum, maximum, False)
    return value


def boolean(value: object, path: str) -> bool:
    if not isinstance(value, bool):
        raise TableError(f"{path} must be true or false (got {value!r})")
    return value


def string(value: object, path: str) -> str:
    if not isinstance(value, str):
        raise TableError(f"{path} must be a string (got {value!r})")
    return value


def choice(value: object, path: str, options: Iterable[str]) -> str:
    """One of ``options`` (strings)."""
    options = list(options)
    if value not in options:
        raise TableError(f"{path} must be one of {', '.join(options)} (got {value!r})")
    return str(value)


def table(value: object, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise TableError(f"{path} must be a table (got {value!r})")
    return value


def is_array(value: object) -> bool:
    """A list or a tuple (any sequence but a string)."""
    return isinstance(value, Sequence) and not isinstance(value, str | bytes)


def array(
    value: object, path: str, of: str = "values", *, n: int | None = None, non_empty: bool = False
) -> Sequence[Any]:
    """An array of exactly ``n`` items, or of at least one when ``non_empty``; ``of`` names
    the items in the message."""
    if not is_array(value) or (n is not None and len(value) != n) or (non_empty and not value):
        what = (
            f"an array of {n}"
            if n is not None
            else "a non-empty array of"
            if non_empty
            else "an array of"
        )
        raise TableError(f"{path} must be {what} {of} (got {value!r})")
    return value


def vector(value: object, path: str, n: int, **bounds: Any) -> tuple[float, ...]:
    """An array of ``n`` numbers, each checked as :func:`number` with ``bounds``."""
    items = array(value, path, "numbers", n=n)
    return tuple(number(v, f"{path}[{i}]", **bounds) for i, v in enumerate(items))


def entry(
    t: Mapping[str, Any],
    path: str,
    key: str,
    default: Any = None,
    check: Callable[..., Any] = number,
    **kw: Any,
) -> Any:
    """``check(t[key], f"{path}.{key}", **kw)``, of ``default`` when the key is absent; None
    when it is absent with no default (an optional key)."""
    value = t.get(key, default)
    return None if value is None else check(value, f"{path}.{key}", **kw)


def require(t: Mapping[str, Any], keys: Iterable[str], path: str) -> None:
    """Every key of ``keys`` is in table ``t`` (at ``path``)."""
    for key in keys:
        if key not in t:
            raise TableError(f"{path}.{key} is required")


def reject_unknown(t: Mapping[str, Any], known: Collection[str], path: str) -> None:
    """No key of table ``t`` (at ``path``) outside ``known``: unknown keys are typos."""
    for key in t:
        if key not in known:
            raise TableError(f"{path}.{key} is not a known key (known: {', '.join(sorted(known))})")


@contextlib.contextmanager
def raising(error: type[TableError]) -> Iterator[None]:
    """Re-raise a TableError of the block (or decorated function) as ``error``."""
    try:
        yield
    except TableError as e:
        if isinstance(e, error):
            raise
        raise error(str(e)) from None
