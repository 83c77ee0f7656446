"""What every MCAP export shares: its input checked against its output, and an output
written as ``OUT.partial`` and renamed at the end, so a failed export leaves no ``OUT``."""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path

from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import Recording
from qddhand.recorder.selection import Selection
from qddhand.recorder.split_set import RecordingPath, open_recordings


@dataclasses.dataclass(frozen=True)
class ExportInput:
    """The recording (or split set) to export, the output path, and the selection's keys
    and log-time window (ns; None: open)."""

    rec: Recording
    dst: Path
    topics: list[str]
    start_ns: int | None
    end_ns: int | None


def export_input(path: RecordingPath, out: str | os.PathLike[str], sel: Selection) -> ExportInput:
    """The export's input, opened and checked (RecordingError for bad input, or an ``out``
    that is the input) before ``out`` is touched."""
    rec = open_recordings(path)
    dst = Path(out)
    if dst.exists() and dst.resolve() == rec.path.resolve():
        raise RecordingError(f"export writes a new file: {dst} is the input")
    start_ns, end_ns = sel.window_ns(rec)
    return ExportInput(rec, dst, sel.topics(rec), start_ns, end_ns)


@contextlib.contextmanager
def partial_file(dst: Path) -> Iterator[Path]:
    """``OUT.partial`` to write in; renamed to ``dst`` when the block ends, removed when it
    fails (an OSError as RecordingError)."""
    partial = dst.with_name(dst.name + ".partial")
    try:
        yield partial
        os.replace(partial, dst)
    except OSError as e:
        partial.unlink(missing_ok=True)
        raise RecordingError(f"cannot write {dst}: {e}") from None
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
