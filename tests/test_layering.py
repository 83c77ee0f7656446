"""Import directions between the project's packages, and no import circle between modules.

Every import counts, at any level: one inside a function still ties two packages together,
and a lazy import that closes a circle (a registry importing its entries, which import it)
is still a circle.
"""

from __future__ import annotations

import ast
import functools
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TESTS = REPO / "tests"
_DIRS = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
#: the repository's top-level package directories (each installed as _DIRS' key)
PACKAGES = tuple(_DIRS.values())
#: installed name prefix -> the directory it is (``qddhand.proto.`` -> ``proto.``)
_INSTALLED = {f"{k}.": f"{v}." for k, v in _DIRS.items() if k != v}
PROCESSES = ("services.physics", "services.foc", "services.coordinator", "services.router")
_BASE = ("scenarios", "proto", "hand_model")
_SHELL = ("services.shell", "services.errors", *_BASE)  # what a process package may use
#: Layer -> the other layers it may import (None: any); every layer may import itself.
ALLOWED: dict[str, tuple[str, ...] | None] = {
    "qddhand": None,
    "recorder": (*_SHELL, "services.coordinator"),  # resim re-runs the coordinator's step
    **dict.fromkeys(PROCESSES, _SHELL),
    "services.shell": ("services.errors", *_BASE),
    "services.errors": (),
    "services": (),  # its __init__ only: a module below belongs to one of the above
    "scenarios": ("proto", "hand_model"),
    "proto": (),
    "hand_model": (),
}


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the project's packages -> its file."""
    return {module_name(p): p for top in PACKAGES for p in sorted((REPO / top).rglob("*.py"))}


@functools.cache
def importable_test_names() -> frozenset[str]:
    """Top-level names under which test code is importable (pytest puts tests dirs on the
    path)."""
    return frozenset({"tests", *(p.stem for p in TESTS.rglob("*.py"))})


def _resolve(name: str) -> str:
    """The project module an imported dotted name lives in (its longest module prefix)."""
    while name not in modules() and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


@functools.cache
def imports(module: str) -> tuple[tuple[int, str], ...]:
    """(line, imported module) of every project or test import in ``module``, at any level."""
    path = modules()[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, up level - 1
                anchor = package.rsplit(".", node.level - 1)[0]
                base = f"{anchor}.{base}" if base else anchor
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in modules() else base for a in node.names
            ]
        else:
            continue
        for name in map(_short, names):
            top = name.split(".")[0]
            if top in PACKAGES or top in importable_test_names():
                out.add((node.lineno, _resolve(name) if top in PACKAGES else name))
    return tuple(sorted(out))


def _short(name: str) -> str:
    """An imported name by its directory (``qddhand.proto.keys`` -> ``proto.keys``)."""
    for installed, short in _INSTALLED.items():
        if name.startswith(installed) or name == installed[:-1]:
            return short[:-1] + name[len(installed) - 1 :]
    return name


def unqualified(path: Path) -> list[str]:
    """The imports in ``path`` of a top-level directory by its bare name (``from proto
    import keys``): found in a checkout, absent once installed (qddhand.proto)."""
    bare = {v[:-1] for v in _INSTALLED.values()}
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [node.module or ""]
        else:
            continue
        out += [
            f"{path.relative_to(REPO)}:{node.lineno} {n}" for n in names if n.split(".")[0] in bare
        ]
    return out


def test_every_import_names_the_installed_package() -> None:
    """The project installs proto, services, ... as qddhand.proto, qddhand.services, ...
    (pyproject's package-dir): code, tests, benches and examples import those names."""
    files = [
        p for top in (*PACKAGES, "tests", "bench", "examples") for p in (REPO / top).rglob("*.py")
    ]
    bad = [u for p in files for u in unqualified(p)]
    assert not bad, "bare imports (write qddhand.NAME):\n" + "\n".join(bad)


def layer(module: str) -> str | None:
    """The most specific layer ``module`` belongs to."""
    return max(
        (n for n in ALLOWED if module == n or module.startswith(n + ".")), key=len, default=None
    )


def where(module: str, line: int) -> str:
    return f"{modules()[module].relative_to(REPO)}:{line}"


def test_every_module_is_in_a_layer() -> None:
    """A new package needs its entry in ALLOWED."""
    assert [m for m in modules() if layer(m) in (None, "services") and m != "services"] == []


def test_packages_import_only_downwards() -> None:
    bad = []
    for src in modules():
        mine = layer(src)
        allowed = ALLOWED[mine]
        for line, dst in imports(src):
            theirs = layer(dst)
            if dst.split(".")[0] in importable_test_names():
                bad.append(f"{where(src, line)} imports {dst} (test code)")
            elif theirs != mine and allowed is not None and theirs not in allowed:
                bad.append(f"{where(src, line)} imports {dst} ({mine} may not use {theirs})")
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles() -> None:
    graph = {src: {dst for _, dst in imports(src) if dst in modules()} - {src} for src in modules()}
    found = []
    for circle in _circles(graph):
        edges = [
            f"  {where(src, line)} imports {dst}"
            for src in circle
            for line, dst in imports(src)
            if dst in circle and dst != src
        ]
        found.append(" <-> ".join(circle) + "\n" + "\n".join(edges))
    assert not found, "import circles:\n" + "\n".join(found)
