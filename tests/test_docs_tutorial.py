"""The documentation cannot rot: the marked blocks of every page (README.md and every
Markdown file under docs/) are the files, commands and outputs they claim to be, and every
page's links resolve.

A marker is an HTML comment on the line right before a fenced block:

- ``<!-- file: PATH -->``: the block is file PATH (repository root), byte for byte, but for
  a trailing newline;
- ``<!-- part: PATH -->``: the block is contained in file PATH;
- ``<!-- run -->`` on a ``python`` block: the block is run as a script (``python -c``) from
  the repository root, 60 s at most, exit 0;
- ``<!-- run -->`` (a ``bash`` block): each line is a command run from the repository root
  (no shell: no pipes, redirections or substitutions; ``#`` starts a comment; a leading
  ``qddhand`` is this interpreter's ``-m qddhand``), 60 s at most, exit 0. A page's run
  blocks run in one test, in the page's order, so a command may read what an earlier block
  of the page wrote: write it under ``/tmp/qddhand-NAME/``, which the test removes before
  the page's first block runs;
- ``<!-- output -->``: right after a run block, every line of this block but ``...`` is a
  line of the output of the run block's last command, in that order;
- ``<!-- covered: TEST -->``: the block (too long to run here) is run by test file TEST,
  which must exist.

Every relative link of the documents resolves to an existing file (or to a page the
documentation build generates, ``GENERATED``), and an ``#anchor`` on a Markdown file to one
of its headings (GitHub's slugs). No network; a page whose run blocks start a stack
(``qddhand run``, ``qddhand batch``) is a ``stack`` test.
"""

from __future__ import annotations

import dataclasses
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = (ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")))
#: the tutorials, in their reading order: each exists and runs or names the test that runs it
TUTORIALS = tuple(
    ROOT / "docs" / "tutorials" / f"{name}.md"
    for name in (
        "first-run",
        "first-recording-in-foxglove",
        "write-a-node",
        "real-boards-over-serial",
        "study-on-dask",
    )
)
#: pages the documentation build writes (from the CLI, the messages, the options, the API
#: and the benchmarks' results): a link to one resolves whether or not it is in the tree
GENERATED = frozenset(
    ROOT / "docs" / page
    for page in (
        "benchmarks.md",
        "reference/cli.md",
        "reference/messages.md",
        "reference/configuration.md",
        "reference/api.md",
        "reference/dependencies.md",
    )
)
#: the subcommands that start a stack of services
STACK_COMMANDS = ("run", "batch")
#: where a page's run blocks write: /tmp/qddhand-NAME/..., removed before they run
OUTPUTS = re.compile(r"^/tmp/qddhand-[\w.-]+(?=/|$)")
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
    for doc in TUTORIALS:
        assert doc.is_file(), doc
        kinds = {b.kind for b in marked_blocks(doc)}
        assert kinds & {"run", "covered"}, f"{doc.relative_to(ROOT)}: no run or covered block"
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


def run(argv: list[str], block: Block) -> str:
    done = subprocess.run(
        argv, cwd=ROOT, capture_output=True, text=True, timeout=TIMEOUT_S, check=False
    )
    assert done.returncode == 0, (
        f"{block}: {shlex.join(argv)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    )
    return done.stdout


def _runs_with_outputs(doc: Path) -> list[tuple[Block, Block | None]]:
    """``doc``'s run blocks in order, each with the output block right after it, if any."""
    pairs = []
    blocks = marked_blocks(doc)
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


def _starts_a_stack(doc: Path) -> bool:
    """Whether a run block of ``doc`` runs ``qddhand run`` or ``qddhand batch``, or is a
    Python script (which drives the stack: qddhand.run_scenario, qddhand.Stack)."""
    for block, _ in _runs_with_outputs(doc):
        if block.lang == "python":
            return True
        for line in block.text.replace("\\\n", " ").splitlines():
            words = line.split()
            if words[:1] == ["qddhand"] and words[1:2] and words[1] in STACK_COMMANDS:
                return True
    return False


def _docs_that_run() -> list:
    return [
        pytest.param(
            doc,
            id=str(doc.relative_to(ROOT)),
            marks=[pytest.mark.stack] if _starts_a_stack(doc) else [],
        )
        for doc in DOCS
        if doc.is_file() and _runs_with_outputs(doc)
    ]


@pytest.mark.parametrize("doc", _docs_that_run())
def test_a_pages_run_blocks_run_in_order(doc: Path) -> None:
    pairs = _runs_with_outputs(doc)
    outputs = {
        mt.group(0)
        for block, _ in pairs
        for argv in commands(block.text)
        for arg in argv
        if (mt := OUTPUTS.match(arg))
    }
    for d in sorted(outputs):  # a clean start: what the page reads, it wrote itself
        shutil.rmtree(d, ignore_errors=True)
    for block, output in pairs:
        if block.lang == "python":  # a script, run whole by this interpreter
            stdout = run([sys.executable, "-c", block.text], block)
        else:
            assert block.lang == "bash", f"{block}: a run block is a ```bash or ```python block"
            argvs = commands(block.text)
            assert argvs, f"{block}: no command"
            stdout = ""
            for argv in argvs:
                stdout = run(argv, block)
        if output is None:
            continue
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


@pytest.mark.parametrize(
    "doc", [d for d in DOCS if d.is_file()], ids=lambda d: str(d.relative_to(ROOT))
)
def test_every_relative_link_resolves(doc: Path) -> None:
    for n, target in links(doc):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ws:
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        assert dest.exists() or dest in GENERATED, (
            f"{doc.relative_to(ROOT)}:{n}: {target}: no such file"
        )
        if anchor and dest.suffix == ".md" and dest.exists():
            assert anchor in anchors(dest), (
                f"{doc.relative_to(ROOT)}:{n}: {target}: no heading #{anchor} in {dest.name}"
            )
