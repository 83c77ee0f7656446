"""The stack's topology, read from compose.yaml (the one place it is declared).

Compose variable interpolation (``${VAR}``, ``${VAR:-default}``, ``${VAR-default}``,
``$$``) is applied with a given environment, so the local launcher starts exactly the
commands and environment Docker Compose would. A service under ``profiles:`` is optional,
as in Compose: it is part of the topology only when one of its profiles is asked for.

compose.yaml declares the two-finger, one-hand stack. :func:`expand` derives the others
from it, on the file's own terms (before interpolation), so that what the launcher runs and
what ``qddhand compose`` prints for Docker Compose are one topology:

- ``fingers=N``: the per-finger services (``focK``, the serial profile's ``boardK``) are
  copied from the file's last one (``foc1``: its name, ``--finger``, healthcheck,
  ``QDD_SERIAL1``) up to finger N-1, or dropped above it; ``depends_on`` follows.
- ``hands=(ID, ...)``: every service but the router is copied once per hand, named
  ``NAME-ID`` (``x-hand: ID``), with ``QDD_HAND_ID`` set to ID and each variable of
  :data:`PER_HAND_VARS` read per hand (``${QDD_RECORD_PATH_ID}``, ``${QDD_SERIALn_ID}``,
  ``${QDD_VIEW_PORT_ID}``, a ``-`` of the id as ``_``); one router serves them all
  (``QDD_ACL_HANDS``: the hands of its secure ACL). In the secure overlay a copy's
  identity ``NAME`` and its credential files become the hand's own (``NAME.ID``).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from qddhand.proto.errors import ProtoError
from qddhand.proto.keys import check_hand_id
from qddhand.services.errors import ConfigError
from qddhand.services.shell.graph import BLOCK, Graph
from qddhand.services.shell.security.acl import scoped

_VAR = re.compile(
    r"\$\$|\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?-)([^}]*))?\}|\$([A-Za-z_][A-Za-z0-9_]*)"
)
#: the service every hand shares
SHARED = ("router",)
#: variables a hand's copy reads under its own name (``QDD_RECORD_PATH`` -> ``_ID``)
PER_HAND_VARS = re.compile(r"\$\{(QDD_(?:RECORD_PATH|SERIAL\d|VIEW_PORT))\b")
_HAND_VAR = re.compile(r"\$\{QDD_HAND_ID\b[^}]*\}")


@dataclasses.dataclass(frozen=True)
class ServiceSpec:
    """One service; ``attach`` False: it runs until stopped (Compose's ``up`` and the
    launcher do not wait for it to end: the router, the viewer). ``ready_file``
    (``x-ready-file``): the launcher starts it before the others and waits for this file
    (an emulated board's pseudo-terminal link, which its bridge opens at start). ``hand``
    (``x-hand``): the hand id of a hand's copy (:func:`expand`), empty in a one-hand file."""

    name: str
    command: tuple[str, ...]
    environment: Mapping[str, str]
    depends_on: tuple[str, ...]
    attach: bool = True
    ready_file: str = ""
    hand: str = ""


def default_compose_path() -> Path:
    """compose.yaml: ``QDD_COMPOSE`` (the image's copy, Dockerfile), else the checkout's, or
    installed, the package's copy (qddhand/compose.yaml: the same two levels up)."""
    given = os.environ.get("QDD_COMPOSE")
    return Path(given) if given else Path(__file__).resolve().parents[2] / "compose.yaml"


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


class _Loader(yaml.SafeLoader):
    """YAML with Compose's merge tags: ``!reset`` (drop what the earlier files said) and
    ``!override`` (replace it instead of merging)."""


class _Tagged:
    def __init__(self, tag: str, value: Any) -> None:
        self.tag, self.value = tag, value


def _tag(tag: str) -> Callable:
    def construct(loader: yaml.SafeLoader, node: yaml.Node) -> _Tagged:
        if isinstance(node, yaml.MappingNode):
            value: Any = loader.construct_mapping(node, deep=True)
        elif isinstance(node, yaml.SequenceNode):
            value = loader.construct_sequence(node, deep=True)
        else:
            value = loader.construct_scalar(node) or None
        return _Tagged(tag, value)

    return construct


_Loader.add_constructor("!reset", _tag("!reset"))
_Loader.add_constructor("!override", _tag("!override"))
#: sequences an overlay replaces (Compose's merge rules); every other sequence is appended to
_REPLACED = {"command", "entrypoint", "test", "profiles"}


def merge(base: Any, over: Any, field: str = "") -> Any:
    """``over`` merged onto ``base`` as ``docker compose -f base -f over`` merges them:
    mappings key by key, the sequences of :data:`_REPLACED` replaced, others appended
    (without repeats), scalars replaced; ``!reset`` drops a value, ``!override`` replaces it."""
    if isinstance(over, _Tagged):
        return None if over.tag == "!reset" else _plain(over.value)
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            if isinstance(v, _Tagged) and v.tag == "!reset":
                out.pop(k, None)
            else:
                out[k] = merge(base.get(k), v, k) if k in base else _plain(v)
        return out
    if isinstance(base, list) and isinstance(over, list) and field not in _REPLACED:
        return base + [x for x in over if x not in base]
    return _plain(over)


def _plain(v: Any) -> Any:
    """``v`` without merge tags (a first file's tags mean nothing)."""
    if isinstance(v, _Tagged):
        return None if v.tag == "!reset" else _plain(v.value)
    if isinstance(v, dict):
        return {
            k: _plain(x) for k, x in v.items() if not (isinstance(x, _Tagged) and x.tag == "!reset")
        }
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def _read_one(path: Path, project_dir: Path, seen: tuple[Path, ...] = ()) -> dict:
    """One compose file, each service's ``extends: {file, service}`` resolved as Compose
    does: the file relative to the project directory (the first ``-f`` file's; an extended
    file's own ``extends`` relative to its directory), the local keys merged over the base's."""
    try:
        doc = yaml.load(path.read_text(), Loader=_Loader)  # a SafeLoader
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"cannot read the topology {path}: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services", {}), dict):
        raise ConfigError(f"{path}: no services (a compose file is a mapping with services:)")
    services = doc.get("services") or {}
    for name, svc in services.items():
        ext = svc.get("extends") if isinstance(svc, dict) else None
        if ext is None:
            continue
        where = f"{path}: services.{name}.extends"
        if isinstance(ext, str):
            ext = {"service": ext}
        if not isinstance(ext, dict) or not isinstance(ext.get("service"), str):
            raise ConfigError(f"{where}: expected {{file: FILE, service: NAME}}")
        base_path = (project_dir / ext["file"]).resolve() if ext.get("file") else path.resolve()
        if base_path in seen:
            raise ConfigError(f"{where}: extends itself through {base_path}")
        if ext.get("file"):
            other = _read_one(base_path, base_path.parent, (*seen, path.resolve()))
        else:
            other = doc
        base = (other.get("services") or {}).get(ext["service"])
        if not isinstance(base, dict) or (base.get("extends") and not ext.get("file")):
            raise ConfigError(f"{where}: no service {ext['service']} in {base_path}")
        local = {k: v for k, v in svc.items() if k != "extends"}
        services[name] = merge(_plain(base), local)
    return doc


def read_compose(path: Path | Sequence[Path] | None = None) -> dict:
    """The YAML document of a compose file, or of several merged in order as ``docker
    compose -f a -f b`` merges them (:func:`merge`); merge keys resolved, as Compose does.
    As in Compose, a relative path in any of them (``extends: {file}``) is relative to the
    project directory, the first file's."""
    paths = [path] if isinstance(path, (str, Path)) else list(path or [default_compose_path()])
    doc: dict = {}
    project_dir = Path(paths[0]).parent  # relative paths of every file resolve here
    for p in map(Path, paths):
        one = _read_one(p, project_dir)
        doc = merge(doc, one) if doc else _plain(one)
    services = doc.get("services")
    if not isinstance(services, dict) or not services:
        raise ConfigError(f"{', '.join(map(str, paths))}: no services")
    for name, svc in services.items():
        if not isinstance(svc, dict):
            raise ConfigError(f"{paths[-1]}: services.{name}: must be a mapping")
    return doc


def _first(path: Path | Sequence[Path] | None) -> Path:
    """The base file of ``path`` (one path or the first of several), for messages."""
    if path is None:
        return default_compose_path()
    return Path(path) if isinstance(path, (str, Path)) else Path(next(iter(path)))


def active(services: Mapping[str, Any], profiles: Iterable[str] = ()) -> dict[str, Any]:
    """The services without ``profiles:`` and those in one of ``profiles``, as in Compose."""
    wanted = set(profiles)
    return {
        n: s for n, s in services.items() if not s.get("profiles") or wanted & set(s["profiles"])
    }


def load_graph(
    path: Path | Sequence[Path] | None = None,
    profiles: Iterable[str] | None = (),
    fingers: int | None = None,
) -> Graph:
    """The checked graph of one hand (base service names) of compose file(s) ``path`` with
    ``profiles`` (None: every profile), for ``fingers`` fingers (:func:`expand`)."""
    services = expand(read_compose(path)["services"], fingers, (), _first(path))
    if profiles is None:
        profiles = {p for s in services.values() for p in s.get("profiles") or ()}
    source = ", ".join(
        map(str, [path] if isinstance(path, (str, Path)) else path or [default_compose_path()])
    )
    return Graph.from_services(active(services, profiles), source).check()


def load_topology(
    env: Mapping[str, str],
    path: Path | Sequence[Path] | None = None,
    profiles: Iterable[str] = (),
    fingers: int | None = None,
    hands: Sequence[str] = (),
) -> dict[str, ServiceSpec]:
    """Services of compose.yaml in dependency order, interpolated with ``env``: those without
    ``profiles:`` and those in one of ``profiles`` (e.g. ``view``: the viewer); ``fingers``
    and ``hands``: the file's stack expanded (:func:`expand`; None / empty: as declared)."""
    services = expand(read_compose(path)["services"], fingers, hands, _first(path))
    path = _first(path)
    specs: dict[str, ServiceSpec] = {}
    for name, s in active(services, profiles).items():
        cmd = s.get("command")
        if not isinstance(cmd, list) or not cmd:
            raise ConfigError(f"{path}: service {name} needs a command list")
        raw_env: Any = s.get("environment") or {}
        specs[name] = ServiceSpec(
            name=name,
            command=tuple(interpolate(str(c), env) for c in cmd),
            environment={k: interpolate(str(v), env) for k, v in raw_env.items()},
            depends_on=_deps(s),
            attach=s.get("attach", True) is not False,
            ready_file=interpolate(str(s.get("x-ready-file") or ""), env),
            hand=str(s.get("x-hand") or ""),
        )
    return _ordered(specs, path)


def expand(
    services: Mapping[str, Any],
    fingers: int | None = None,
    hands: Sequence[str] = (),
    path: Path | None = None,
) -> dict[str, Any]:
    """The services of a compose file (raw, before interpolation) for ``fingers`` fingers
    and one copy per hand of ``hands`` (see the module's docstring); a new mapping."""
    out = dict(services)
    if fingers is not None:
        if fingers < 1:
            raise ConfigError(f"a hand needs at least one finger (got {fingers})")
        families = finger_families(services)
        for family in families:
            out = _fingers(out, family, families, fingers, path or default_compose_path())
    if hands:
        out = _hands(out, hands)
    return out


def finger_families(services: Mapping[str, Any]) -> tuple[str, ...]:
    """The per-finger service families (``foc`` of ``foc0``, ``foc1``): the services whose
    ``x-qddhand`` block names a finger, in file order. An overlay that declares no block
    (compose.secure.yaml) has the packaged compose.yaml's families."""
    families: list[str] = []
    for name, s in services.items():
        block = s.get(BLOCK) if isinstance(s, dict) else None
        family = re.sub(r"\d+$", "", name)
        if isinstance(block, dict) and "finger" in block and family not in families:
            families.append(family)
    if families or any(isinstance(s, dict) and BLOCK in s for s in services.values()):
        return tuple(families)
    return finger_families(read_compose(default_compose_path())["services"])


def hand_var(name: str, hand_id: str) -> str:
    """The variable a hand's copy reads instead of ``name`` (``QDD_RECORD_PATH_h1``)."""
    return f"{name}_{hand_id.replace('-', '_')}"


def _deps(s: Mapping[str, Any]) -> tuple[str, ...]:
    deps = s.get("depends_on") or []
    return tuple(deps.keys() if isinstance(deps, dict) else deps)


def _rewrite(value: Any, subs: Sequence[tuple[re.Pattern, str]]) -> Any:
    """``value`` (YAML data) with every string, mapping key included, rewritten by ``subs``."""
    if isinstance(value, str):
        for pattern, repl in subs:
            value = pattern.sub(repl, value)
        return value
    if isinstance(value, dict):
        return {_rewrite(k, subs): _rewrite(v, subs) for k, v in value.items()}
    if isinstance(value, list):
        return [_rewrite(v, subs) for v in value]
    return copy.deepcopy(value)


def _with_deps(s: Mapping[str, Any], rename: Callable[[str], list[str]]) -> dict[str, Any]:
    """Service ``s`` with each dependency ``d`` replaced by ``rename(d)`` (a list form stays
    a list; a mapping's condition is copied to every new name)."""
    deps = s.get("depends_on")
    if not deps:
        return dict(s)
    if isinstance(deps, dict):
        new: Any = {n: copy.deepcopy(c) for d, c in deps.items() for n in rename(d)}
    else:
        new = [n for d in deps for n in rename(d)]
    return {**s, "depends_on": new}


def _fingers(
    services: dict[str, Any], family: str, families: Sequence[str], n: int, path: Path
) -> dict[str, Any]:
    """``family``'s services for fingers 0..n-1, the missing ones copied from the last (its
    references to any per-finger service of ``families`` renamed to the copy's finger)."""
    member = re.compile(rf"{family}(\d)")
    present = sorted(int(m.group(1)) for m in map(member.fullmatch, services) if m)
    if not present:
        return services
    last = present[-1]
    template = services[f"{family}{last}"]
    cmd = template.get("command")  # none in an overlay (compose.secure.yaml)
    if cmd is not None and (not isinstance(cmd, list) or "--finger" not in cmd[:-1]):
        raise ConfigError(f"{path}: service {family}{last} needs a --finger N command")

    def copy_for(k: int) -> dict[str, Any]:
        subs = [
            (re.compile(rf"\b({'|'.join(families)}){last}\b"), rf"\g<1>{k}"),
            (re.compile(rf"\bQDD_SERIAL{last}\b"), f"QDD_SERIAL{k}"),
        ]
        s = _rewrite(template, subs)
        if cmd is not None:
            s["command"][s["command"].index("--finger") + 1] = str(k)
        if isinstance(s.get(BLOCK), dict):  # its node's keys are this finger's
            s[BLOCK]["finger"] = k
        return s

    def rename(d: str) -> list[str]:
        m = member.fullmatch(d)
        if not m:
            return [d]
        k = int(m.group(1))
        if k >= n:
            return []
        return [d] + [f"{family}{j}" for j in range(last + 1, n)] * (k == last)

    out: dict[str, Any] = {}
    for name, s in services.items():
        m = member.fullmatch(name)
        if m and int(m.group(1)) >= n:
            continue
        out[name] = _with_deps(s, rename)
        if name == f"{family}{last}":
            for k in range(last + 1, n):
                out[f"{family}{k}"] = _with_deps(copy_for(k), rename)
    return out


def _own_identity(s: dict[str, Any], name: str, hand_id: str) -> dict[str, Any]:
    """Service ``s`` (identity ``name``) with its hand's own identity and credential files
    (``name.ID``, ``/name.ID.crt``: services.shell.security.acl.scoped)."""
    ident = scoped(name, hand_id)
    c = _rewrite(s, [(re.compile(rf"/{name}(\.(?:crt|key|password))$"), rf"/{ident}\1")])
    c["environment"]["QDD_IDENTITY"] = ident
    return c


def _shared(s: Mapping[str, Any], hands: Sequence[str]) -> dict[str, Any]:
    """The router of ``hands``: on the first's key space (its health), its secure ACL
    granting each hand's identities their own hand (``QDD_ACL_HANDS``)."""
    c = _rewrite(s, [(_HAND_VAR, hands[0])])
    if isinstance(c.get("environment"), dict):
        c["environment"]["QDD_ACL_HANDS"] = ",".join(hands)
    return c


def _hands(services: dict[str, Any], hands: Sequence[str]) -> dict[str, Any]:
    """One copy per hand of every service but the router's, named ``NAME-ID``."""
    for h in hands:
        try:
            check_hand_id(h)
        except ProtoError as e:
            raise ConfigError(str(e)) from None
    if len(set(hands)) != len(hands):
        raise ConfigError(f"hand ids must differ (got {', '.join(hands)})")
    clash = len({hand_var("", h) for h in hands}) != len(hands)
    if clash:  # their per-hand variables would be one
        raise ConfigError(f"hand ids {', '.join(hands)} differ only by - and _")
    out = {n: _shared(s, hands) for n, s in services.items() if n in SHARED}
    for h in hands:
        subs = [
            (_HAND_VAR, h),
            (PER_HAND_VARS, lambda m, h=h: "${" + hand_var(m.group(1), h)),
        ]
        for name, s in services.items():
            if name in SHARED:
                continue
            c = _rewrite(s, subs)
            env = c.get("environment")
            if isinstance(env, dict) and "QDD_HAND_ID" in env:
                env["QDD_HAND_ID"] = h
            if isinstance(env, dict) and env.get("QDD_IDENTITY") == name:  # the secure overlay
                c = _own_identity(c, name, h)
            c["x-hand"] = h
            out[f"{name}-{h}"] = _with_deps(c, lambda d, h=h: [d if d in SHARED else f"{d}-{h}"])
    return out


def base_name(name: str) -> str:
    """The compose service a stack's process runs: a hand's copy ``physics-h1`` -> ``physics``."""
    return name.split("-", 1)[0]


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


@functools.cache
def _packaged_graph(profiles: tuple[str, ...] | None, fingers: int | None) -> Graph:
    return load_graph(profiles=profiles, fingers=fingers)


def service_graph(
    graph_json: str, profiles: tuple[str, ...] | None = (), fingers: int | None = None
) -> Graph:
    """The graph a service runs in: ``graph_json`` (``QDD_GRAPH``, what ``qddhand run`` and
    ``qddhand compose`` pass), else compose.yaml's with ``profiles`` (None: all) for
    ``fingers`` fingers."""
    if graph_json:
        return Graph.from_json(graph_json)
    return _packaged_graph(profiles, fingers)
