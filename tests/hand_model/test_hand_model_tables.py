"""hand_model.tables: every refusal is a TableError (a ValueError) starting with the path."""

from __future__ import annotations

import math

import pytest

from qddhand.hand_model import tables as t
from qddhand.hand_model.errors import HandModelError, ParamError, TableError


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: t.number([1], "a.b"), "a.b must be a number (got [1])"),
        (lambda: t.number(True, "a.b"), "a.b must be a number (got True)"),
        (lambda: t.number("1", "a.b"), "a.b must be a number (got '1')"),
        (lambda: t.number(math.inf, "a.b"), "a.b must be finite (got inf)"),
        (lambda: t.number(math.nan, "a.b"), "a.b must be finite (got nan)"),
        (lambda: t.number(0, "a.b", positive=True), "a.b must be > 0 (got 0.0)"),
        (lambda: t.number(-1, "a.b", minimum=0.0), "a.b must be >= 0 (got -1.0)"),
        (lambda: t.number(1.5, "a.b", maximum=1.0), "a.b must be <= 1 (got 1.5)"),
        (lambda: t.integer(1.0, "a.n"), "a.n must be an integer (got 1.0)"),
        (lambda: t.integer(1.5, "a.n", whole_floats=True), "a.n must be an integer (got 1.5)"),
        (lambda: t.integer(False, "a.n"), "a.n must be an integer (got False)"),
        (lambda: t.integer(3, "a.n", maximum=2), "a.n must be <= 2 (got 3)"),
        (lambda: t.boolean(1, "a.f"), "a.f must be true or false (got 1)"),
        (lambda: t.string(1, "a.s"), "a.s must be a string (got 1)"),
        (lambda: t.choice("c", "a.k", ("a", "b")), "a.k must be one of a, b (got 'c')"),
        (lambda: t.choice([1], "a.k", {"a": 1}), "a.k must be one of a (got [1])"),
        (lambda: t.table([], "a"), "a must be a table (got [])"),
        (lambda: t.array("ab", "a.v"), "a.v must be an array of values (got 'ab')"),
        (
            lambda: t.array([], "a.v", "tables", non_empty=True),
            "a.v must be a non-empty array of tables (got [])",
        ),
        (
            lambda: t.vector([1, 2, 3], "a.v", 2),
            "a.v must be an array of 2 numbers (got [1, 2, 3])",
        ),
        (lambda: t.vector([1, "x"], "a.v", 2), "a.v[1] must be a number (got 'x')"),
        (lambda: t.vector([1, -1], "a.v", 2, minimum=0.0), "a.v[1] must be >= 0 (got -1.0)"),
        (lambda: t.require({"x": 1}, ("x", "y"), "a"), "a.y is required"),
        (
            lambda: t.reject_unknown({"z": 1}, ("y", "x"), "a"),
            "a.z is not a known key (known: x, y)",
        ),
        (lambda: t.entry({"k": [1]}, "a", "k"), "a.k must be a number (got [1])"),
    ],
)
def test_refusals_start_with_the_path(call, message: str) -> None:
    with pytest.raises(TableError) as e:
        call()
    assert str(e.value) == message
    assert isinstance(e.value, ValueError) and isinstance(e.value, HandModelError)


def test_accepted_values() -> None:
    assert t.number(2, "x") == 2.0 and type(t.number(2, "x")) is float
    assert (
        t.integer(2.0, "x", whole_floats=True) == 2
        and type(t.integer(2.0, "x", whole_floats=True)) is int
    )
    assert t.vector((1, 2.5), "x", 2) == (1.0, 2.5)
    assert t.entry({}, "a", "k", 0.5, minimum=0.0) == 0.5
    assert t.entry({}, "a", "k") is None  # absent, no default: an optional key
    assert t.entry({"k": [1, 2]}, "a", "k", check=t.vector, n=2) == (1.0, 2.0)


def test_raising_turns_a_table_error_into_the_callers_error() -> None:
    @t.raising(ParamError)
    def check(v: object) -> float:
        return t.number(v, "motor.kv")

    with pytest.raises(ParamError, match=r"motor\.kv must be a number"):
        check("x")
    assert check(3) == 3.0
    assert issubclass(ParamError, TableError)
