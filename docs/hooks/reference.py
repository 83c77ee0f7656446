"""mkdocs hook: the reference pages, generated at build time from the code, never copied.

- ``reference/cli.md``: every ``qddhand`` command's help, from the argparse parsers
  (:func:`qddhand.cli.build_parser`);
- ``reference/messages.md``: the wire contract's keys and message types with their fields,
  units and JSON Schema (:mod:`qddhand.proto`);
- ``reference/configuration.md``: every service option as flag, ``QDD_*`` variable and TOML
  key (:data:`qddhand.services.shell.config.OPTIONS`);
- ``benchmarks.md``: the rows the benches append to ``bench/results/*.jsonl``.

A page listed here that also exists as a file in docs/ is an error: it would hide one of them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import shutil
import textwrap
import tomllib
from pathlib import Path

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[2]
#: the installed package layout (qddhand.proto is proto/, ...) as symlinks, for mkdocstrings
#: to read the sources by the names users import (mkdocs.yml: its python handler's paths)
API_TREE = ROOT / "build" / "api-tree"


def layout_api_tree() -> None:
    """build/api-tree/qddhand: the package as pyproject's package-dir installs it. Made in
    place, link by link (two builds at once, as the test workers run them, both succeed)."""
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    want = {e.name: e for e in (ROOT / dirs["qddhand"]).iterdir() if e.suffix == ".py"}
    want |= {n.removeprefix("qddhand."): ROOT / d for n, d in dirs.items() if n != "qddhand"}
    top = API_TREE / "qddhand"
    top.mkdir(parents=True, exist_ok=True)
    for link in top.iterdir():
        if link.name not in want or not link.is_symlink() or link.readlink() != want[link.name]:
            if link.is_dir() and not link.is_symlink():
                shutil.rmtree(link, ignore_errors=True)
            else:
                link.unlink(missing_ok=True)
    for name, target in want.items():
        with contextlib.suppress(FileExistsError):
            (top / name).symlink_to(target, target_is_directory=target.is_dir())


def _help(p: argparse.ArgumentParser) -> str:
    return p.format_help().rstrip()


def _subcommands(p: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    out = []
    for a in p._actions:  # argparse keeps its subparsers here
        if isinstance(a, argparse._SubParsersAction):
            out += list(a.choices.items())
    return out


def cli_page() -> str:
    from qddhand.cli import build_parser

    top = build_parser()
    lines = [
        "# Command line",
        "",
        "Generated from the argparse parsers of `qddhand` (`qddhand/cli.py`): what",
        "`qddhand COMMAND --help` prints. Exit codes: 0 success (a run: passed), 1 a run's",
        "verdict failed or a control request was refused, 2 bad input or an error, with one",
        "`error:` line.",
        "",
        "```text",
        _help(top),
        "```",
        "",
    ]

    def walk(prefix: str, p: argparse.ArgumentParser, depth: int) -> None:
        for name, sub in _subcommands(p):
            title = f"{prefix} {name}"
            lines.extend([f"{'#' * depth} `{title}`", "", "```text", _help(sub), "```", ""])
            walk(title, sub, min(depth + 1, 4))

    walk("qddhand", top, 2)
    return "\n".join(lines)


def _type_of(s: dict) -> str:
    if "const" in s:
        return f"const {s['const']!r}"
    t = s.get("type", "")
    if t == "array":
        n = (s.get("minItems"), s.get("maxItems"))
        size = f"{n[0]}" if n[0] == n[1] and n[0] is not None else f"{n[0] or 0}..{n[1] or ''}"
        return f"array[{size}] of {_type_of(s.get('items', {}))}"
    if (
        t == "object"
        and "additionalProperties" in s
        and isinstance(s["additionalProperties"], dict)
    ):
        return f"map of {_type_of(s['additionalProperties'])}"
    if "enum" in s:
        return " \\| ".join(repr(v) for v in s["enum"])
    bounds = [
        f"{op} {s[k]}"
        for k, op in (
            ("minimum", "≥"),
            ("maximum", "≤"),
            ("minLength", "len ≥"),
            ("maxLength", "len ≤"),
        )
        if k in s
    ]
    return t + (f" ({', '.join(bounds)})" if bounds else "")


def messages_page() -> str:
    from qddhand.proto import keys
    from qddhand.proto import messages as m

    by_type: dict[type, list[str]] = {}
    for pattern, cls in keys.patterns():
        by_type.setdefault(cls, []).append(pattern)
    lines = [
        "# Messages and keys",
        "",
        "Generated from the wire contract (`proto/messages.py`, `proto/keys.py`). Every",
        "message is a msgpack map with the fields below and the schema version `v`; a",
        "decoder refuses any other field, a missing one or a value out of its bounds. Keys",
        "are under `hand/{id}/`; units are in the field names (`_nm`, `_rad_s`, `_a`,",
        "`_ns`, `_m`). A user type declared with `@message` (`qddhand.api`) gets the same",
        "treatment and serves its schema on `hand/{id}/@schema/KEY`.",
        "",
        "| message | version | keys (regular expressions on the suffix) |",
        "|---|---|---|",
    ]
    for cls in m.ALL_MESSAGES:
        pats = (
            ", ".join(f"`{p}`".replace("|", "\\|") for p in by_type.get(cls, []))
            or "queryable `control`"
        )
        lines.append(f"| [`{cls.NAME}`](#{cls.NAME}) | {cls.VERSION} | {pats} |")
    lines.append("")
    for cls in m.ALL_MESSAGES:
        schema = cls.json_schema()
        lines += [
            f"## {cls.NAME}",
            "",
            f"`{cls.__name__}`, version {cls.VERSION}. {' '.join(schema['description'].split())}",
            "",
        ]
        lines += ["| field | type | description |", "|---|---|---|"]
        for name, s in schema["properties"].items():
            desc = s.get("description", "").replace("|", "\\|")
            lines.append(f"| `{name}` | {_type_of(s)} | {desc} |")
        lines += [
            "",
            f'??? note "JSON Schema of {cls.NAME}"',
            "",
            "    ```json",
            textwrap.indent(json.dumps(schema, indent=2), "    "),
            "    ```",
            "",
        ]
    return "\n".join(lines)


def configuration_page() -> str:
    from qddhand.services.shell.config import ENV_PREFIX, OPTIONS

    lines = [
        "# Configuration",
        "",
        "Generated from the service options (`services/shell/config.py`). Every service",
        "and `qddhand node` takes each option as a flag, a `QDD_*` environment variable or a",
        "key of the TOML file given by `--config` (`QDD_CONFIG`); the first of flag,",
        "environment, file and default that is set wins. A bad value stops the service",
        "before it opens a session, with one line naming the option, where it came from and",
        "what is accepted.",
        "",
        "| flag | environment | TOML key | default | meaning |",
        "|---|---|---|---|---|",
    ]
    for o in OPTIONS:
        flag = "--" + o.name.replace("_", "-")
        default = ",".join(o.default) if isinstance(o.default, tuple) else o.default
        default = f"`{default}`" if default not in ("", None) else "(none)"
        text = o.help.replace("|", "\\|")
        lines.append(
            f"| `{flag}` | `{ENV_PREFIX}{o.name.upper()}` | `{o.name}` | {default} | {text} |"
        )
    lines += [
        "",
        "An example file:",
        "",
        "```toml",
        'hand_id = "h1"',
        'clock = "realtime"',
        "rt_priority = 50",
        "```",
        "",
    ]
    return "\n".join(lines)


def benchmarks_page() -> str:
    rows = []
    for f in sorted((ROOT / "bench" / "results").glob("*.jsonl")):
        for line in f.read_text().splitlines():
            if line.strip():
                rows.append(json.loads(line))
    rows.sort(key=lambda r: (r["bench"], r["date"]))
    lines = [
        "# Benchmarks",
        "",
        "Generated from `bench/results/*.jsonl`, one row per bench run that was kept",
        "(`./dev bench NAME --save`). Every bench measures its baseline in the same run, on",
        "the same machine: the ratio is the figure to compare, the absolute values move with",
        "the machine's load. Medians.",
        "",
    ]
    for bench in sorted({r["bench"] for r in rows}):
        mine = [r for r in rows if r["bench"] == bench]
        lines += [f"## {bench}", "", mine[-1].get("what", ""), ""]
        lines += [
            "| date | machine | commit | figure | baseline | ratio |",
            "|---|---|---|---|---|---|",
        ]
        for r in mine:
            mach = f"{r['machine']['cores']} cores, {r['machine']['cpu']}"
            rev = r["commit"][:10] + "+dirty" * r["commit"].endswith("+dirty")
            lines.append(
                f"| {r['date']} | {mach} | `{rev}` | {r['figure']} | {r['baseline']}"
                f" | {r['ratio']} |"
            )
        lines.append("")
    if not rows:
        lines.append("No bench run has been kept yet.")
    return "\n".join(lines)


def dependencies_page() -> str:
    """pyproject.toml's requirements, each with its range, the lock's version and what it is
    for (the comment on its line in pyproject.toml)."""
    text = (ROOT / "pyproject.toml").read_text()
    project = tomllib.loads(text)["project"]
    locked = {}
    for raw in (ROOT / "constraints.txt").read_text().splitlines():
        line = raw.split("#")[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            locked[_canon(name)] = version
    why = {}
    for line in text.splitlines():
        m = re.match(r'\s*"([^"]+)",?\s*#\s*(.+)$', line)
        if m:
            why[m.group(1)] = m.group(2).strip()

    def table(reqs: list[str]) -> list[str]:
        rows = ["| package | range | locked | what for |", "|---|---|---|---|"]
        for r in reqs:
            name = re.split(r"[<>=!~\[ ]", r, maxsplit=1)[0]
            spec = re.sub(r"^\[[^\]]*\]", "", r[len(name) :]).strip() or "any"
            pin = locked.get(_canon(name), "")
            rows.append(f"| `{name}` | `{spec}` | {pin} | {why.get(r, '')} |")
        return rows

    lines = [
        "# Dependencies",
        "",
        "Generated from `pyproject.toml` (compatible ranges: what `pip install qddhand`",
        "accepts) and `constraints.txt` (the lock: the versions tested together, which",
        "`./dev`, CI and the Docker image install; `./dev lock` remakes it). Python 3.11.",
        "",
        "## Required",
        "",
        *table(project["dependencies"]),
        "",
    ]
    for extra, reqs in project["optional-dependencies"].items():
        own = [r for r in reqs if not r.startswith("qddhand")]
        incl = [r for r in reqs if r.startswith("qddhand")]
        lines += [f"## Extra `{extra}`", "", f"`pip install 'qddhand[{extra}]'`."]
        if incl:
            lines += [f"It includes {', '.join(f'`{r}`' for r in incl)}."]
        lines += ["", *table(own), ""]
    lines += [
        "## Outside Python",
        "",
        "- Docker Engine with Compose v2, for [Docker Compose](../how-to/docker-compose.md);",
        "  `scripts/docker-e2e` installs both from the package registries.",
        "- iproute2 and root, for `scripts/netns-hosts`",
        "  ([several computers on one machine](../how-to/several-hosts.md)).",
        "- [Foxglove](https://foxglove.dev) or PlotJuggler, to look at recordings.",
        "",
    ]
    return "\n".join(lines)


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _params_appendix(markdown: str) -> str:
    """reference/hand-parameters.md: every parameter and derived value, generated (what
    ``qddhand params`` prints), after the page's explanation of where they come from."""
    from qddhand.cli import params_document
    from qddhand.hand_model.params import DEFAULT_PARAMS

    d = params_document(DEFAULT_PARAMS)
    return markdown + "\n".join(
        [
            "",
            "## Every parameter (generated)",
            "",
            "The paper's hand as `qddhand params` prints it (`hand_model/params.py`):",
            "",
            "```json",
            json.dumps(d, indent=2),
            "```",
            "",
        ]
    )


PAGES = {
    "reference/dependencies.md": dependencies_page,
    "reference/cli.md": cli_page,
    "reference/messages.md": messages_page,
    "reference/configuration.md": configuration_page,
    "benchmarks.md": benchmarks_page,
}


layout_api_tree()  # at load: before mkdocstrings reads its paths (on_config)

#: a Markdown link (not an image) to a relative target
_LINK = re.compile(r"(?<!!)\[([^\]]*)\]\((?!https?:|mailto:|#)([^)\s]+)\)")


def on_page_markdown(markdown: str, page, config, files: Files) -> str:
    """A link to a repository file outside docs/ (an example, a script) has no page on the
    site: it becomes the file's path as code, once it is checked to exist (a broken one
    fails the build)."""
    here = Path(config["docs_dir"]) / page.file.src_uri

    def outside(m: re.Match) -> str:
        target = m.group(2).split("#")[0]
        path = (here.parent / target).resolve()
        if not target or path.is_relative_to(Path(config["docs_dir"]).resolve()):
            return m.group(0)
        if not path.exists():
            raise RuntimeError(f"{page.file.src_uri}: link to {target}: no such file")
        return (
            f"{m.group(1)} (`{path.relative_to(ROOT)}`)"
            if m.group(1)
            else f"`{path.relative_to(ROOT)}`"
        )

    if page.file.src_uri == "reference/hand-parameters.md":
        markdown = _params_appendix(markdown)
    return _LINK.sub(outside, markdown)


def on_files(files: Files, config) -> Files:
    for uri, make in PAGES.items():
        if files.get_file_from_path(uri) is not None:
            raise RuntimeError(f"docs/{uri} is generated: remove the file")
        files.append(File.generated(config, uri, content=make()))
    return files
