"""Which chunks of a recording are damaged, and the one line that says so.

A reading command reads chunks with their CRCs checked (recorder.reader); when one fails,
:func:`damage_line` names every damaged chunk with its time range and points to ``qddhand
recover``, which salvages the intact ones. ``qddhand info --verify`` checks every chunk
(:func:`damaged`) without decoding a message."""

from __future__ import annotations

import dataclasses
import io
import os
import struct
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

#: what reading a damaged chunk can raise (beside RecordingError)
READ_ERRORS = (McapError, ValueError, struct.error, EOFError, zstandard.ZstdError, KeyError)


@dataclasses.dataclass(frozen=True)
class ChunkDamage:
    index: int  # 1-based, in file order
    start_ns: int  # log time of its first message
    end_ns: int  # and of its last
    why: str


def damaged(path: str | os.PathLike[str]) -> tuple[int, list[ChunkDamage]]:
    """(chunk count, the damaged chunks) of a recording whose summary reads: each chunk
    read at its indexed offset, decompressed, its CRC compared."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        for i, ix in enumerate(indexes, 1):
            f.seek(ix.chunk_start_offset)
            why = _check(f.read(ix.chunk_length))
            if why:
                out.append(ChunkDamage(i, ix.message_start_time, ix.message_end_time, why))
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


def damage_line(path: Path, session_s, error: BaseException) -> str:
    """The one line for a read that failed with ``error``: the damaged chunks by number and
    session time (``session_s``: log ns -> s), or the error itself when no chunk is."""
    try:
        n, bad = damaged(path)
    except READ_ERRORS:
        bad, n = [], 0
    if not bad:
        return f"{path}: corrupt data ({type(error).__name__}: {error})"
    which = ", ".join(
        f"{d.index} ({session_s(d.start_ns):.3f} .. {session_s(d.end_ns):.3f} s)" for d in bad
    )
    word = "chunk" if len(bad) == 1 else "chunks"
    return (
        f"{path}: {word} {which} of {n} damaged ({bad[0].why}); "
        f"`qddhand recover {path}` salvages the {n - len(bad)} intact"
    )
