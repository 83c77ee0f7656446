"""A batch study's results file: JSON Lines, a header line, then one line per finished trial.

The header ``{"qddhand_batch": 1, "study": {...}, "progress": {...}}`` carries the study's
definition (batch_plan.Study) and where it stands; it is padded with spaces to a fixed width
and rewritten in place as trials finish, so ``tail -f`` and ``head -1`` both tell the state
of a running study. Each trial line is written whole and flushed to disk when the trial
ends: a study stopped in any way loses at most its trials in flight, and a last line cut
short by a crash is dropped when the file is opened again. While a study runs its file is
locked, so a second ``--resume`` of it is refused instead of running trials twice.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from qddhand.batch_plan import differences
from qddhand.services.errors import ConfigError

FORMAT = 1
#: bytes of the header line kept free for the progress figures (it grows if they need more)
SLACK = 4096


def _header(definition: Mapping[str, Any], progress: Mapping[str, Any]) -> bytes:
    return json.dumps({"qddhand_batch": FORMAT, "study": definition, "progress": progress}).encode()


def _parse(path: Path, data: bytes) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """(header, trial rows, bytes of whole lines): ConfigError unless a results file."""
    lines = data.split(b"\n")
    try:
        head = json.loads(lines[0])
        if head.get("qddhand_batch") != FORMAT:
            raise ValueError
    except (ValueError, AttributeError):
        raise ConfigError(f"{path}: not a qddhand batch results file") from None
    rows, good = [], len(lines[0]) + 1
    for n, line in enumerate(lines[1:-1], 2):  # the last piece has no newline: cut short
        try:
            rows.append(json.loads(line))
        except ValueError:
            raise ConfigError(f"{path} line {n}: not JSON (the file is damaged)") from None
        good += len(line) + 1
    return head, rows, good


def read_results(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(header, trial rows) of a results file, running or not."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"cannot read {path}: {e.strerror or e}") from None
    head, rows, _ = _parse(path, data)
    return head, rows


class ResultsFile:
    """The open results file of a running study (the writer's side)."""

    def __init__(self, path: Path, fd: int, definition: Mapping[str, Any], width: int) -> None:
        self.path, self.fd, self.definition, self.width = path, fd, dict(definition), width

    @classmethod
    def open(
        cls, path: str | Path, definition: Mapping[str, Any], resume: bool
    ) -> tuple[ResultsFile, list[dict[str, Any]]]:
        """The file and the trials it already holds: a new file, or with ``resume`` the
        study's own file (ConfigError if it exists without ``resume``, or holds another
        study, or another batch has it open)."""
        path = Path(path)
        if path.exists() and not resume:
            raise ConfigError(f"{path} exists: --resume to go on with its study, or another --out")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(f"{path} is in use by another running batch") from None
        try:
            data = os.pread(fd, os.fstat(fd).st_size, 0)
            if not data:
                new = cls(path, fd, definition, len(_header(definition, {})) + SLACK)
                new.set_progress({})
                return new, []
            head, rows, good = _parse(path, data)
            diff = differences(head["study"], definition)
            if diff:
                raise ConfigError(
                    f"{path} holds another study (it differs in {', '.join(diff)}): run it "
                    "with the same scenario and options, or choose another --out"
                )
            os.ftruncate(fd, good)  # a last line cut short by a crash
            return cls(path, fd, definition, len(data.split(b"\n", 1)[0])), rows
        except BaseException:
            os.close(fd)
            raise

    def append(self, row: Mapping[str, Any]) -> None:
        """One finished trial, on disk when this returns."""
        line = json.dumps(row).encode() + b"\n"
        os.lseek(self.fd, 0, os.SEEK_END)
        os.write(self.fd, line)
        os.fsync(self.fd)

    def set_progress(self, progress: Mapping[str, Any]) -> None:
        """Rewrite the header in place (the whole file, if the figures outgrew it)."""
        head = _header(self.definition, progress)
        if len(head) <= self.width:
            os.pwrite(self.fd, head.ljust(self.width) + b"\n", 0)
            return
        width = len(head) + SLACK
        size = os.fstat(self.fd).st_size
        rest = os.pread(self.fd, size, self.width + 1)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_bytes(head.ljust(width) + b"\n" + rest)
        fd = os.open(tmp, os.O_RDWR)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.replace(tmp, self.path)
        os.close(self.fd)
        self.fd, self.width = fd, width

    def close(self, discard: bool = False) -> None:
        """Close (with ``discard``: and remove) the file."""
        with contextlib.suppress(OSError):
            os.close(self.fd)
        if discard:
            self.path.unlink(missing_ok=True)
