"""Which chunks of a recording are damaged, and the one line that says so.

A reading command reads chunks with their CRCs checked (recorder.reader); when one fails,
:func:`damage_line` names every damaged chunk with its byte offset and time range and points
to ``qddhand recover``, which salvages the intact ones. ``qddhand info --verify`` and
``replay`` (before it publishes anything) check the chunks first (:func:`check_chunks`)
without decoding a message. mcap's reader skips an attachment's CRC: every opening checks
them (:func:`damaged_attachments`), so a flipped byte in the scenario file a recording
carries is named, not read as a broken scenario."""

from __future__ import annotations

import dataclasses
import io
import os
import struct
import zlib
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from qddhand.recorder.errors import RecordingError

#: what reading a damaged chunk can raise (beside RecordingError); OverflowError: a
#: flipped uncompressed size past 2**63 (zstandard)
READ_ERRORS = (
    McapError,
    ValueError,
    struct.error,
    EOFError,
    zstandard.ZstdError,
    KeyError,
    OverflowError,
)


class _Sized(io.BufferedReader):
    """A file whose reads stop at its end, so that a record length a flipped byte made
    huge (2**60) reads what is there, which the mcap reader reports as a short record,
    instead of asking for that much memory (a MemoryError)."""

    end = 0  # the file's size, bytes

    def read(self, size: int | None = -1, /) -> bytes:
        if size is not None and size > 0:
            size = min(size, max(0, self.end - self.tell()))
        return super().read(size)


def open_sized(path: str | os.PathLike[str]) -> io.BufferedReader:
    """``path`` opened for the mcap reader (binary, seekable, reads bounded by its size)."""
    f = _Sized(io.FileIO(path, "rb"))
    f.end = os.fstat(f.fileno()).st_size
    return f


@dataclasses.dataclass(frozen=True)
class ChunkDamage:
    index: int  # 1-based, in file order
    offset: int  # byte offset of its record in the file
    start_ns: int  # log time of its earliest message (chunk index)
    end_ns: int  # and of its latest
    why: str


def damaged(
    path: str | os.PathLike[str], start_ns: int | None = None, end_ns: int | None = None
) -> tuple[int, list[ChunkDamage]]:
    """(chunk count, the damaged chunks) of a recording whose summary reads: each chunk
    read at its indexed offset, decompressed, its CRC compared; only the chunks with a
    message in the log-time window [``start_ns``, ``end_ns``) when given."""
    out = []
    with open_sized(path) as f:
        summary = make_reader(f).get_summary()
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        for i, ix in enumerate(indexes, 1):
            if (start_ns is not None and ix.message_end_time < start_ns) or (
                end_ns is not None and ix.message_start_time >= end_ns
            ):
                continue
            f.seek(ix.chunk_start_offset)
            why = _check(f.read(ix.chunk_length))
            if why:
                out.append(
                    ChunkDamage(
                        i, ix.chunk_start_offset, ix.message_start_time, ix.message_end_time, why
                    )
                )
    return len(indexes), out


def _check(raw: bytes) -> str:
    """Why the chunk record ``raw`` is unreadable ('' if it reads)."""
    try:
        rec = next(iter(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records))
        if not isinstance(rec, Chunk):
            return "no chunk record at its indexed offset"
        breakup_chunk(rec, validate_crc=True)
    except CRCValidationError:
        return "its CRC does not match: bytes changed"
    except StopIteration:
        return "cut short"
    except READ_ERRORS as e:
        return f"unreadable ({type(e).__name__}: {e})"
    return ""


def check_chunks(
    path: Path, session_s, start_ns: int | None = None, end_ns: int | None = None
) -> int:
    """The number of chunks of ``path`` when those of the window (:func:`damaged`) read,
    else RecordingError: :func:`damage_line`."""
    n, bad = damaged(path, start_ns, end_ns)
    if bad:
        whole = start_ns is None and end_ns is None
        raise RecordingError(_line(path, session_s, n, bad, whole))
    return n


def damaged_attachments(f: io.BufferedIOBase, summary) -> list[str]:
    """The names of the attachments of an open file whose CRC does not match, each record
    read whole at the offset ``summary`` (its mcap Summary) indexes (a CRC of 0: none
    written, nothing to check)."""
    bad = []
    for ix in summary.attachment_indexes:
        f.seek(ix.offset)
        raw = f.read(ix.length)
        crc = int.from_bytes(raw[-4:], "little") if len(raw) == ix.length else -1
        if crc and zlib.crc32(raw[9:-4]) != crc:  # after the opcode and record length
            bad.append(ix.name)
    return bad


def attachment_line(path: Path, names: list[str]) -> str:
    """The one line for damaged attachments, pointing to ``qddhand recover``."""
    which = ", ".join(repr(n) for n in names)
    word = "attachment" if len(names) == 1 else "attachments"
    return (
        f"{path}: {word} {which} damaged (its CRC does not match); `qddhand recover {path} "
        "-o OUT.mcap` salvages the rest without it"
    )


def damage_line(path: Path, session_s, error: BaseException) -> str:
    """The one line for a read that failed with ``error``: the damaged chunks by number,
    byte offset and session time (``session_s``: log ns -> s), or the error itself when no
    chunk is."""
    try:
        n, bad = damaged(path)
    except READ_ERRORS:
        bad, n = [], 0
    if not bad:
        return f"{path}: corrupt data ({type(error).__name__}: {error})"
    return _line(path, session_s, n, bad)


def _line(path: Path, session_s, n: int, bad: list[ChunkDamage], whole: bool = True) -> str:
    """``bad`` of the ``n`` chunks in words; ``whole``: every chunk was checked."""
    which = ", ".join(
        f"{d.index} (byte {d.offset}, {session_s(d.start_ns):.3f} .. {session_s(d.end_ns):.3f} s)"
        for d in bad
    )
    word = "chunk" if len(bad) == 1 else "chunks"
    return (
        f"{path}: {word} {which} of {n} damaged ({bad[0].why}); "
        f"`qddhand recover {path} -o OUT.mcap` salvages the "
        + (f"{n - len(bad)} intact" if whole else "intact ones")
    )
