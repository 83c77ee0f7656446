"""qddhand: the control middleware of the impedance-controlled quasi-direct-drive hand.

For scripts (:mod:`qddhand.scripting`): :func:`run_scenario` runs a scenario to its
verdict, :class:`Stack` keeps a stack running to steer it and read its streams. For nodes:
:mod:`qddhand.api`. Both are imported on first use, so that ``import qddhand.proto`` (which
every service does) stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["ConfigError", "Result", "ScenarioError", "Stack", "StackError", "run_scenario"]

if TYPE_CHECKING:
    from qddhand.scripting import (
        ConfigError,
        Result,
        ScenarioError,
        Stack,
        StackError,
        run_scenario,
    )


def __getattr__(name: str) -> Any:
    if name in __all__:
        from qddhand import scripting

        return getattr(scripting, name)
    raise AttributeError(f"module 'qddhand' has no attribute {name!r}")
