"""Task state machines: each turns time and encoder estimates into one goal per finger.

Tasks share the one impedance core (:mod:`qddhand.services.coordinator.impedance`); they only decide
targets, gains and phases (:mod:`.base`). A scenario's ``[task]`` table names its ``kind``,
one of :data:`TASKS` or a kind an installed plug-in adds (entry point group
``qddhand.tasks``, :mod:`qddhand.scenarios.plugins`); every other key is a parameter of that kind
(see its module).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from qddhand.scenarios import plugins
from qddhand.services.coordinator.tasks.base import Task
from qddhand.services.coordinator.tasks.coin_pick import CoinPickTask
from qddhand.services.coordinator.tasks.hold import HoldTask
from qddhand.services.coordinator.tasks.palm_regrasp import PalmRegraspTask
from qddhand.services.coordinator.tasks.press import PressTask
from qddhand.services.coordinator.tasks.press_sweep import PressSweepTask
from qddhand.services.coordinator.tasks.smack_snatch import SmackSnatchTask
from qddhand.services.coordinator.tasks.trajectory import TrajectoryTask

__all__ = ["TASKS", "Task", "make_task"]

TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        HoldTask,
        PressTask,
        PressSweepTask,
        TrajectoryTask,
        SmackSnatchTask,
        CoinPickTask,
        PalmRegraspTask,
    )
}


def task_class(kind: object) -> Any:
    """What builds a task of ``kind``: a built-in Task class or a plug-in's (loaded); a
    TableError names a kind neither provides (and the entry point group to install it in), a
    PluginError (a ScenarioError and a ValueError) a clash, a failed import or an unfit
    object."""
    return plugins.resolve(plugins.TASKS_GROUP, kind, "task.kind", TASKS, Task)


def make_task(spec: Mapping[str, Any], n_fingers: int) -> Task:
    """The task of a ``[task]`` table for a hand of ``n_fingers``; a TableError or a
    PluginError (both ValueErrors) names the bad key."""
    return task_class(spec.get("kind"))(dict(spec), n_fingers)
