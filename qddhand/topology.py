"""The stack's topology, read from compose.yaml (the one place it is declared).

Compose variable interpolation (``${VAR}``, ``${VAR:-default}``, ``${VAR-default}``,
``$$``) is applied with a given environment, so the local launcher starts exactly the
commands and environment Docker Compose would. A service under ``profiles:`` is optional,
as in Compose: it is part of the topology only when one of its profiles is asked for.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from services.errors import ConfigError

_VAR = re.compile(
    r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?-)([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)"
)


@dataclasses.dataclass(frozen=True)
class ServiceSpec:
    """One service; ``attach`` False: it runs until stopped (Compose's ``up`` and the
    launcher do not wait for it to end: the router, the viewer). ``ready_file``
    (``x-ready-file``): the launcher starts it before the others and waits for this file
    (an emulated board's pseudo-terminal link, which its bridge opens at start)."""

    name: str
    command: tuple[str, ...]
    environment: Mapping[str, str]
    depends_on: tuple[str, ...]
    attach: bool = True
    ready_file: str = ""


def default_compose_path() -> Path:
    return Path(__file__).resolve().parent.parent / "compose.yaml"


def interpolate(value: str, env: Mapping[str, str]) -> str:
    def sub(mt: re.Match) -> str:
        if mt.group(0) == "$$":
            return "$"
        name = mt.group(1) or mt.group(4)
        op, default = mt.group(2), mt.group(3) or ""
        v = env.get(name)
        if op == ":-" and not v:
            return default
        if op == "-" and v is None:
            return default
        return v or ""

    return _VAR.sub(sub, value)


def load_topology(
    env: Mapping[str, str], path: Path | None = None, profiles: Iterable[str] = ()
) -> dict[str, ServiceSpec]:
    """Services of compose.yaml in dependency order, interpolated with ``env``: those without
    ``profiles:`` and those in one of ``profiles`` (e.g. ``view``: the viewer)."""
    wanted = set(profiles)
    path = path or default_compose_path()
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"cannot read the topology {path}: {e}") from None
    services = doc.get("services") if isinstance(doc, dict) else None
    if not isinstance(services, dict) or not services:
        raise ConfigError(f"{path}: no services")
    specs: dict[str, ServiceSpec] = {}
    for name, s in services.items():
        if s.get("profiles") and not wanted & set(s["profiles"]):
            continue
        cmd = s.get("command")
        if not isinstance(cmd, list) or not cmd:
            raise ConfigError(f"{path}: service {name} needs a command list")
        raw_env: Any = s.get("environment") or {}
        deps = s.get("depends_on") or []
        specs[name] = ServiceSpec(
            name=name,
            command=tuple(interpolate(str(c), env) for c in cmd),
            environment={k: interpolate(str(v), env) for k, v in raw_env.items()},
            depends_on=tuple(deps.keys() if isinstance(deps, dict) else deps),
            attach=s.get("attach", True) is not False,
            ready_file=interpolate(str(s.get("x-ready-file") or ""), env),
        )
    return _ordered(specs, path)


def _ordered(specs: dict[str, ServiceSpec], path: Path) -> dict[str, ServiceSpec]:
    out: dict[str, ServiceSpec] = {}
    visiting: set[str] = set()

    def visit(n: str) -> None:
        if n in out:
            return
        if n in visiting or n not in specs:
            raise ConfigError(f"{path}: bad dependency on {n!r}")
        visiting.add(n)
        for d in specs[n].depends_on:
            visit(d)
        out[n] = specs[n]

    for n in specs:
        visit(n)
    return out
