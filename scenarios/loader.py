"""Scenarios: a world, a wrist motion, a task, gains, a duration and a success criterion.

A scenario is one TOML file in ``scenarios/``, in an installed plug-in (entry point group
``qddhand.scenarios``, :mod:`qddhand.scenarios.plugins`), or at any path. Top-level keys::

    name = "press"                  # shown in recordings and verdicts
    description = "one line shown by `qddhand scenarios`"
    duration_s = 3.0
    hand = "three_finger"           # optional: a packaged hand (hand_model/hands/) or a TOML
                                    # path; default the paper's two-finger hand
    [clock]   dt_s = 0.001, impedance_every = 5
    [world]   objects, wrist keyframes, initial joint angles (physics only)
    [task]    kind = "hold" | "press" | ...  plus the task's parameters (coordinator only)
    [success] kind = "contact_force" | "track" | ...  (judged by physics on ground truth)

``--set key=value`` overrides any dotted key before validation; the value is read as a TOML
value (``task.k_y_n_m=50``, ``duration_s=2``, ``task.x_d_m=[0.0,-0.09]``), else as a string.
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from qddhand.scenarios import plugins as plugins_mod
from qddhand.scenarios.errors import ScenarioError

_ALLOWED = {
    "name",
    "description",
    "duration_s",
    "hand",
    "clock",
    "world",
    "task",
    "success",
    "random",
}


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    dt_s: float
    impedance_every: int
    world: Mapping[str, Any]
    task: Mapping[str, Any]
    success: Mapping[str, Any]
    source: str
    raw: Mapping[str, Any]
    hand: str = ""  # the hand parameters: a packaged hand's name or a path; "" = the paper's

    @property
    def n_ticks(self) -> int:
        """Number of control ticks (physics steps) in the run."""
        return round(self.duration_s / self.dt_s)

    @property
    def dt_ns(self) -> int:
        return round(self.dt_s * 1e9)

    @property
    def impedance_period_s(self) -> float:
        """The coordinator's step period, s: its first step is at this session time."""
        return self.impedance_every * self.dt_s


def scenario_dir() -> Path:
    return Path(str(resources.files("qddhand.scenarios")))


def _builtin() -> dict[str, Path]:
    return {p.stem: p for p in sorted(scenario_dir().glob("*.toml"))}


def list_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every packaged scenario and every installed plug-in's
    (:mod:`qddhand.scenarios.plugins`, group ``qddhand.scenarios``), sorted by name; a plug-in's
    description ends with ``[plug-in <distribution>]``."""
    builtin = _builtin()
    plugins = plugins_mod.scenario_files(builtin)
    out = []
    files = {**builtin, **{n: p for n, (p, _) in plugins.items()}}
    for name, p in sorted(files.items()):
        try:
            desc = str(tomllib.loads(p.read_text()).get("description", ""))
        except tomllib.TOMLDecodeError as e:
            desc = f"(invalid TOML: {e})"
        if name in plugins:
            desc = f"{desc} [plug-in {plugins[name][1]}]".lstrip()
        out.append((name, desc))
    return out


def _path_for(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path:
        if not p.is_file():
            raise ScenarioError(f"scenario file {name_or_path} does not exist")
        return p
    builtin = _builtin()
    plugins = plugins_mod.scenario_files(builtin, name_or_path)
    if name_or_path in plugins:
        return plugins[name_or_path][0]
    if name_or_path not in builtin:
        known = ", ".join(n for n, _ in list_scenarios())
        raise ScenarioError(
            f"unknown scenario {name_or_path!r} (known: {known}); no installed package"
            f" provides it in entry point group {plugins_mod.SCENARIOS_GROUP!r} (pip install"
            " the plug-in package that provides it)"
        )
    return builtin[name_or_path]


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict, overrides: Mapping[str, str]) -> dict:
    """Set dotted keys (``task.k_y_n_m``) to TOML-parsed values; unknown top-level keys fail."""
    out = copy.deepcopy(raw)
    for key, text in overrides.items():
        parts = key.split(".")
        if parts[0] not in _ALLOWED:
            raise ScenarioError(f"--set {key}: unknown scenario key {parts[0]!r}")
        node = out
        for part in parts[:-1]:
            nxt = node.get(part) if isinstance(node, dict) else None
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ScenarioError(f"--set {key}: {part!r} is not a table")
            node = nxt
        node[parts[-1]] = _parse_value(text)
    return out


def load_scenario(name_or_path: str, overrides: Mapping[str, str] | None = None) -> Scenario:
    """Load, override and validate a scenario; ScenarioError names the offending key."""
    path = _path_for(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario {path}: invalid TOML: {e}") from None
    raw = apply_overrides(raw, overrides or {})
    unknown = sorted(set(raw) - _ALLOWED)
    if unknown:
        raise ScenarioError(f"scenario {path}: unknown key {unknown[0]!r}")
    clock = raw.get("clock", {})
    if not isinstance(clock, dict):
        raise ScenarioError(f"scenario {path}: [clock] must be a table (dt_s, impedance_every)")
    try:
        duration = float(raw.get("duration_s", 0))
        dt = float(clock.get("dt_s", 0.001))
        every = clock.get("impedance_every", 5)
    except (TypeError, ValueError) as e:
        raise ScenarioError(f"scenario {path}: {e}") from None
    if not 0 < duration <= 3600:
        raise ScenarioError(f"scenario {path}: duration_s must be within (0, 3600] s")
    if type(every) is not int:
        raise ScenarioError(
            f"scenario {path}: clock.impedance_every must be an integer (got {every!r})"
        )
    if not 1e-5 <= dt <= 0.01:
        raise ScenarioError(f"scenario {path}: clock.dt_s must be within [1e-5, 0.01] s")
    if not 1 <= every <= 100:
        raise ScenarioError(f"scenario {path}: clock.impedance_every must be within [1, 100]")
    for table in ("task", "success"):
        if not isinstance(raw.get(table), dict) or "kind" not in raw[table]:
            raise ScenarioError(f"scenario {path}: [{table}] with a kind is required")
    hand = raw.get("hand", "")
    if not isinstance(hand, str):
        raise ScenarioError(f"scenario {path}: hand must be a hand's name or path (got {hand!r})")
    return Scenario(
        name=str(raw.get("name", path.stem)),
        description=str(raw.get("description", "")),
        duration_s=duration,
        dt_s=dt,
        impedance_every=every,
        world=raw.get("world", {}),
        task=raw["task"],
        success=raw["success"],
        source=str(path),
        raw=raw,
        hand=hand,
    )
