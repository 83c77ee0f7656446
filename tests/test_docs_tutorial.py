"""The node tutorial and the graph reference cannot rot: their marked blocks are the files,
commands and outputs they claim to be, and their links resolve.

A marker is an HTML comment on the line right before a fenced block:

- ``<!-- file: PATH -->``: the block is file PATH (repository root), byte for byte, but for
  a trailing newline;
- ``<!-- part: PATH -->``: the block is contained in file PATH;
- ``<!-- run -->`` (a ``bash`` block): each line is a command run from the repository root
  (no shell: no pipes, redirections or substitutions; ``#`` starts a comment; a leading
  ``qddhand`` is this interpreter's ``-m qddhand``), 60 s at most, exit 0;
- ``<!-- output -->``: right after a run block, every line of this block but ``...`` is a
  line of the output of the run block's last command, in that order;
- ``<!-- covered: TEST -->``: the block (too long to run here) is run by test file TEST,
  which must exist.

Every relative link of the documents resolves to an existing file, and an ``#anchor`` on a
Markdown file to one of its headings (GitHub's slugs). No network, no stack.
"""

from __future__ import annotations

import dataclasses
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "docs" / "tutorials" / "write-a-node.md", ROOT / "docs" / "graph.md")
MARKER = re.compile(r"<!--\s*(file|part|run|output|covered)(?::\s*(\S+))?\s*-->")
FENCE = re.compile(r"^(```+)\s*([\w+-]*)\s*$")
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
SHELL_OPERATORS = ("|", ">", "<", "&&", "||", ";", "$(", "`")
TIMEOUT_S = 60


@dataclasses.dataclass(frozen=True)
class Block:
    doc: Path
    line: int  # of the opening fence, 1-based
    kind: str  # the marker's
    arg: str
    lang: str
    text: str

    def __str__(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line} ({self.kind} {self.arg})".strip()


def marked_blocks(doc: Path) -> list[Block]:
    """The marked fenced blocks of ``doc``; a marker not followed by a fence is an error."""
    lines = doc.read_text().splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        mt = MARKER.fullmatch(lines[i].strip())
        if not mt:
            i += 1
            continue
        kind, arg = mt.group(1), mt.group(2) or ""
        assert (kind in ("file", "part", "covered")) == bool(arg), (
            f"{doc.relative_to(ROOT)}:{i + 1}: marker {lines[i].strip()} "
            + ("needs a path" if not arg else "takes no path")
        )
        fence = FENCE.match(lines[i + 1]) if i + 1 < len(lines) else None
        assert fence, f"{doc.relative_to(ROOT)}:{i + 1}: marker not right before a ``` fence"
        ticks, lang = fence.group(1), fence.group(2)
        end = next(
            (j for j in range(i + 2, len(lines)) if lines[j].strip() == ticks),
            None,
        )
        assert end is not None, f"{doc.relative_to(ROOT)}:{i + 2}: unclosed fence"
        text = "\n".join(lines[i + 2 : end])
        blocks.append(Block(doc, i + 2, kind, arg, lang, text))
        i = end + 1
    return blocks


ALL = [b for doc in DOCS if doc.is_file() for b in marked_blocks(doc)]


def _of(kind: str) -> list[Block]:
    return [b for b in ALL if b.kind == kind]


def test_the_documents_exist_and_mark_their_blocks() -> None:
    assert DOCS[0].is_file(), DOCS[0]
    kinds = {b.kind for b in ALL}
    assert {"file", "part", "run", "output", "covered"} <= kinds, kinds


@pytest.mark.parametrize("block", _of("file"), ids=str)
def test_a_file_block_is_the_file(block: Block) -> None:
    path = ROOT / block.arg
    assert path.is_file(), f"{block}: no file {block.arg}"
    assert block.text.rstrip("\n") == path.read_text().rstrip("\n"), (
        f"{block}: differs from {block.arg}; copy the file into the block again"
    )


@pytest.mark.parametrize("block", _of("part"), ids=str)
def test_a_part_block_is_in_the_file(block: Block) -> None:
    path = ROOT / block.arg
    assert path.is_file(), f"{block}: no file {block.arg}"
    assert block.text.strip("\n") in path.read_text(), f"{block}: not a part of {block.arg}"


@pytest.mark.parametrize("block", _of("covered"), ids=str)
def test_a_covered_block_names_an_existing_test(block: Block) -> None:
    assert (ROOT / block.arg).is_file(), f"{block}: no test file {block.arg}"


def commands(text: str) -> list[list[str]]:
    """The commands of a run block, one per line (``\\`` continues a line)."""
    out = []
    for line in text.replace("\\\n", " ").splitlines():
        argv = shlex.split(line, comments=True)
        if not argv:
            continue
        bad = [op for op in SHELL_OPERATORS if any(op in a for a in argv)]
        assert not bad, f"{line!r}: a run block's line is one command, no shell ({bad[0]})"
        if argv[0] == "qddhand":
            argv = [sys.executable, "-m", "qddhand", *argv[1:]]
        out.append(argv)
    return out


def run(argv: list[str]) -> str:
    done = subprocess.run(
        argv, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S, check=False
    )
    assert done.returncode == 0, (
        f"{shlex.join(argv)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    )
    return done.stdout


def _runs_with_outputs() -> list[tuple[Block, Block | None]]:
    pairs = []
    for doc in DOCS:
        blocks = marked_blocks(doc) if doc.is_file() else []
        for i, b in enumerate(blocks):
            if b.kind == "run":
                nxt = blocks[i + 1] if i + 1 < len(blocks) else None
                pairs.append((b, nxt if nxt is not None and nxt.kind == "output" else None))
            elif b.kind == "output":
                before = blocks[i - 1] if i else None
                assert before is not None and before.kind == "run", (
                    f"{b}: an output block follows a run block"
                )
    return pairs


@pytest.mark.parametrize("pair", _runs_with_outputs(), ids=lambda p: str(p[0]))
def test_a_run_block_runs(pair: tuple[Block, Block | None]) -> None:
    block, output = pair
    assert block.lang == "bash", f"{block}: a run block is a ```bash block"
    argvs = commands(block.text)
    assert argvs, f"{block}: no command"
    stdout = ""
    for argv in argvs:
        stdout = run(argv)
    if output is None:
        return
    got = stdout.splitlines()
    at = 0
    for want in output.text.splitlines():
        if want.strip() == "...":
            continue
        try:
            at = got.index(want, at) + 1
        except ValueError:
            pytest.fail(f"{output}: line {want!r} is not in the output (in order):\n{stdout}")


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading."""
    text = re.sub(r"[`*]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip()).lower()  # `_` stays
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(doc: Path) -> set[str]:
    out: set[str] = set()
    fenced = False
    for line in doc.read_text().splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (mt := re.match(r"#{1,6}\s+(.*)", line)):
            slug = github_slug(mt.group(1))
            n = 1
            base = slug
            while slug in out:
                slug, n = f"{base}-{n}", n + 1
            out.add(slug)
    return out


def links(doc: Path) -> list[tuple[int, str]]:
    """(line, target) of every link of ``doc`` outside fenced blocks."""
    out = []
    fenced = False
    for n, line in enumerate(doc.read_text().splitlines(), 1):
        if line.startswith("```"):
            fenced = not fenced
            continue
        if not fenced:
            out.extend((n, t) for t in LINK.findall(re.sub(r"`[^`]*`", "", line)))
    return out


@pytest.mark.parametrize("doc", [d for d in DOCS if d.is_file()], ids=lambda d: d.name)
def test_every_relative_link_resolves(doc: Path) -> None:
    for n, target in links(doc):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ws:
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        assert dest.exists(), f"{doc.relative_to(ROOT)}:{n}: {target}: no such file"
        if anchor and dest.suffix == ".md":
            assert anchor in anchors(dest), (
                f"{doc.relative_to(ROOT)}:{n}: {target}: no heading #{anchor} in {dest.name}"
            )
