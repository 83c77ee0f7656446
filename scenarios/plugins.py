"""Plug-ins: tasks, judges and scenarios that installed packages add through entry points.

A package declares them in its ``pyproject.toml`` (``examples/wave_task/`` is one)::

    [project.entry-points."qddhand.tasks"]
    wave = "qddhand_wave.task:WaveTask"
    [project.entry-points."qddhand.judges"]
    wave_tracked = "qddhand_wave.judge:WaveTrackedJudge"
    [project.entry-points."qddhand.scenarios"]
    qddhand_wave = "qddhand_wave.scenarios"

The three groups and what each entry point's value must be:

``qddhand.tasks``
    name = a ``[task] kind``; value = a subclass of
    :class:`qddhand.services.coordinator.tasks.base.Task` (or any callable ``(spec, n_fingers) ->
    Task``), built exactly like a built-in task.
``qddhand.judges``
    name = a ``[success] kind``; value = a subclass of
    :class:`qddhand.services.physics.judges.base.Judge` (or any callable ``(spec, dt_s, *, task,
    params) -> Judge``), built exactly like a built-in judge.
``qddhand.scenarios``
    name = a label of the collection (shown in messages); value = a *package* (a module
    path, no ``:attr``) whose directory holds scenario ``*.toml`` files, each a scenario
    named by its file's stem (``wave.toml``: ``qddhand run wave``).

A name is one thing: a plug-in's task or judge kind, or scenario name, that is also a
built-in's or another plug-in's is an error naming both (nothing is silently shadowed). A
plug-in is imported only when one of its names is needed (a scenario collection: when a
name is not a built-in scenario, or when scenarios are listed), so a broken plug-in
affects only what uses it; its import failing is one :class:`PluginError` naming the
distribution and the exception. A kind that no installed package provides is one
TableError (``task.kind must be one of ...``, a bad value like any other) naming the entry
point group and the name, suggesting ``pip install``; an unknown scenario name likewise
(a ScenarioError). Entry points are
read once per process (:func:`clear_cache` forgets them, for tests).

PluginError is a ScenarioError (the CLI prints it as one ``error:`` line) and a ValueError
(what a task's or judge's bad parameter is, so every caller that reports those reports it).
"""

from __future__ import annotations

import functools
import importlib.metadata
from collections.abc import Collection, Iterable, Mapping
from importlib import resources
from pathlib import Path
from types import ModuleType
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.tables import string
from qddhand.scenarios.errors import ScenarioError

TASKS_GROUP = "qddhand.tasks"
JUDGES_GROUP = "qddhand.judges"
SCENARIOS_GROUP = "qddhand.scenarios"
NODES_GROUP = "qddhand.nodes"
#: what a name of each group is, in messages
WHAT = {
    TASKS_GROUP: "task",
    JUDGES_GROUP: "judge",
    SCENARIOS_GROUP: "scenario",
    NODES_GROUP: "node",
}


class PluginError(ScenarioError, ValueError):
    """A plug-in that clashes with another name, fails to load or is not what its group
    needs."""


@functools.cache
def entry_points(group: str) -> tuple[importlib.metadata.EntryPoint, ...]:
    """The installed entry points of ``group`` (sys.path order; read once per process)."""
    return tuple(importlib.metadata.entry_points(group=group))


def clear_cache() -> None:
    """Forget the entry points read so far (after installing a plug-in in-process, tests)."""
    entry_points.cache_clear()


def provider(ep: importlib.metadata.EntryPoint) -> str:
    """The distribution (name and version) that declares ``ep``."""
    dist = getattr(ep, "dist", None)
    return f"{dist.name} {dist.version}" if dist is not None else "an unknown distribution"


def describe(ep: importlib.metadata.EntryPoint) -> str:
    return f"plug-in {provider(ep)} (entry point {ep.name!r} = {ep.value!r} in group {ep.group!r})"


def pip_hint(group: str, name: str) -> str:
    return (
        f"no installed package provides entry point {name!r} in group {group!r}"
        " (pip install the plug-in package that provides it)"
    )


def names(group: str) -> list[str]:
    """The names the installed plug-ins declare in ``group``, sorted (nothing imported)."""
    return sorted({ep.name for ep in entry_points(group)})


def find(group: str, name: str, builtin: Collection[str]) -> importlib.metadata.EntryPoint | None:
    """The one entry point ``name`` of ``group``, None without one; PluginError when two
    distributions declare it or when it is also a built-in's name."""
    eps = [ep for ep in entry_points(group) if ep.name == name]
    what = WHAT.get(group, "plug-in")
    if name in builtin and eps:
        raise PluginError(
            f"{what} {name!r} is defined twice: built into qddhand and by {describe(eps[0])};"
            " uninstall the plug-in or rename its entry point"
        )
    if len(eps) > 1:
        raise PluginError(
            f"{what} {name!r} is defined twice: by {describe(eps[0])} and by {describe(eps[1])};"
            " uninstall one of them"
        )
    return eps[0] if eps else None


def load(ep: importlib.metadata.EntryPoint) -> Any:
    """The object ``ep`` names, imported; PluginError naming its distribution and the
    exception when that fails."""
    try:
        return ep.load()
    except Exception as e:  # anything a plug-in's import raises is the plug-in's fault
        raise PluginError(f"{describe(ep)} failed to load: {type(e).__name__}: {e}") from None


def resolve(
    group: str,
    kind: object,
    path: str,
    builtin: Mapping[str, Any],
    base: type | None = None,
) -> Any:
    """What builds kind ``kind`` (the value at dotted ``path``, e.g. ``task.kind``): the
    built-in of that name or the plug-in's entry point loaded, which must be a callable and,
    if a class, a subclass of ``base``. A TableError (a bad value at ``path``) when neither
    provides it; PluginError when it clashes, fails to load or is unfit."""
    name = string(kind, path)
    ep = find(group, name, builtin)
    if ep is None:
        if name in builtin:
            return builtin[name]
        known = ", ".join([*builtin, *(n for n in names(group) if n not in builtin)])
        raise TableError(f"{path} must be one of {known} (got {name!r}); {pip_hint(group, name)}")
    obj = load(ep)
    why = _unfit(obj, base) if base else None
    if why:
        raise PluginError(f"{describe(ep)}: {why}")
    return obj


def _unfit(obj: Any, base: type) -> str | None:
    """Why ``obj`` cannot build a ``base`` (None: it can)."""
    if isinstance(obj, type) and not issubclass(obj, base):
        return f"{obj.__qualname__} is not a {base.__name__} ({base.__module__}.{base.__name__})"
    return None if callable(obj) else f"{obj!r} is not a {base.__name__} class"


def _scenario_files(ep: importlib.metadata.EntryPoint) -> list[Path]:
    obj = load(ep)
    if not isinstance(obj, ModuleType) or not hasattr(obj, "__path__"):
        raise PluginError(
            f"{describe(ep)}: must name a package (a directory of scenario *.toml files),"
            f" not {type(obj).__name__} {obj!r}"
        )
    return sorted(Path(str(resources.files(obj))).glob("*.toml"))


def scenario_files(builtin: Iterable[str], name: str | None = None) -> dict[str, tuple[Path, str]]:
    """Scenario name -> (file, :func:`provider`) of every installed plug-in scenario;
    PluginError when a name is defined twice (by a plug-in and a built-in, or by two
    plug-ins) or a collection fails to load. With ``name``, only what finding that one name
    needs: only clashes of ``name`` are errors, and a collection that fails to load is one
    only when ``name`` is found nowhere else (a broken plug-in may be the one providing
    it)."""
    builtin = set(builtin)
    out: dict[str, tuple[Path, str]] = {}
    by: dict[str, importlib.metadata.EntryPoint] = {}
    failed: list[PluginError] = []
    for ep in entry_points(SCENARIOS_GROUP):
        try:
            files = _scenario_files(ep)
        except PluginError as e:
            failed.append(e)
            continue
        for p in files:
            stem = p.stem
            if name is not None and stem != name:
                continue
            if stem in builtin:
                raise PluginError(
                    f"scenario {stem!r} is defined twice: built into qddhand and by"
                    f" {describe(ep)} ({p}); uninstall the plug-in or rename its file"
                )
            if stem in by:
                raise PluginError(
                    f"scenario {stem!r} is defined twice: by {describe(by[stem])}"
                    f" ({out[stem][0]}) and by {describe(ep)} ({p}); uninstall one of them"
                )
            out[stem], by[stem] = (p, provider(ep)), ep
    if failed and (name is None or (name not in out and name not in builtin)):
        raise failed[0]
    return out
