"""The shared builders of valid wire messages (proto_factories) are complete and valid."""

from __future__ import annotations

import math

import pytest
from proto_factories import EXAMPLES, example

from qddhand.proto import messages as m
from qddhand.proto.fields import Float


def test_every_message_has_an_example() -> None:
    assert set(EXAMPLES) == set(m.ALL_MESSAGES)
    for cls in m.ALL_MESSAGES:
        assert set(EXAMPLES[cls]) == {n for n, _ in cls.KINDS}, cls.__name__


@pytest.mark.parametrize("cls", m.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_examples_are_valid_and_finite(cls: type) -> None:
    x = example(cls)
    assert isinstance(x, cls)
    assert x.tick >= 0
    assert x.t_ns >= 0
    for name, kind in cls.KINDS:
        if isinstance(kind, Float):
            assert math.isfinite(getattr(x, name))
