"""Salvaging a truncated recording (the Python mcap library has no recover: docs/design.md §6).

The file is read front to back with mcap's ``StreamReader`` (what ``NonSeekingReader``
wraps; used directly here to count chunks and check each chunk's CRC) over the prefix of
*complete* records only: a record is complete when its 9-byte header and its whole body lie
inside the file, so a cut in the middle of a record never reaches the parser. Everything in
a complete chunk, and every schema, channel, metadata record and attachment before the cut,
is written to a new, finished MCAP file. A chunk whose record is whole but whose content
is damaged (its CRC does not match) is skipped and counted, and the salvage goes on with the
next; the schemas and channels come from the file's summary too when it still reads, so that
the messages after a damaged chunk keep their channels. An attachment whose CRC the
summary's index shows wrong is left out, named in the ``recovered`` record.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from qddhand.recorder import format as fmt
from qddhand.recorder.chunks import READ_ERRORS, damaged_attachments, open_sized
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import MAGIC, check_file
from qddhand.recorder.writer import McapOut

_HEADER = struct.Struct("<BQ")  # opcode, record length


def complete_prefix(f: io.BufferedIOBase, size: int) -> int:
    """Byte length of the file's prefix made of the magic and complete records only."""
    pos = len(MAGIC)
    while pos + _HEADER.size <= size:
        f.seek(pos)
        opcode, length = _HEADER.unpack(f.read(_HEADER.size))
        end = pos + _HEADER.size + length
        if opcode == 0 or end > size:
            break
        pos = end
        if opcode == Opcode.FOOTER:
            break
    return pos


class _Bounded(io.RawIOBase):
    """A read-only view of the first ``limit`` bytes of a file."""

    def __init__(self, f: io.BufferedIOBase, limit: int) -> None:
        self.f, self.left = f, limit
        f.seek(0)

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # type: ignore[override]
        n = min(len(b), self.left)
        data = self.f.read(n) if n else b""
        b[: len(data)] = data
        self.left -= len(data)
        return len(data)


class _Copier:
    """Copies records into the new file, registering schemas and channels as found."""

    def __init__(self, out: McapOut) -> None:
        self.out = out
        self.damaged_attachments: set[str] = set()  # by the summary's index: left out
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, int] = {}  # old channel id -> new
        self.messages = 0

    def add(self, r: object) -> None:
        if isinstance(r, Schema):
            self.schemas[r.id] = r
        elif isinstance(r, Channel) and r.id not in self.channels:
            s = self.schemas.get(r.schema_id)
            sid = self.out.schema(s.name, s.encoding, s.data) if s is not None else 0
            self.channels[r.id] = self.out.channel(r.topic, sid, r.message_encoding)
        elif isinstance(r, Message) and r.channel_id in self.channels:
            self.out.message(self.channels[r.channel_id], r.log_time, r.publish_time, r.data)
            self.messages += 1
        elif isinstance(r, Metadata):
            self.out.metadata_raw(r.name, r.metadata)
        elif isinstance(r, Attachment) and r.name not in self.damaged_attachments:
            self.out.attachment(r.name, r.data, r.media_type, r.log_time)


def recover(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> tuple[int, int]:
    """Write every complete chunk/message of ``path`` into a new file ``out``.

    Returns (messages, chunks) salvaged. Adds a ``recovered`` metadata record.
    """
    src = check_file(path)
    dst = Path(out)
    if dst.exists() and dst.resolve() == src.resolve():
        raise RecordingError(f"recover writes a new file: {dst} is the input")
    size = src.stat().st_size
    chunks = 0
    with open_sized(src) as f:
        keep = complete_prefix(f, size)
        w = McapOut(dst)
        copier = _Copier(w)
        with contextlib.suppress(*READ_ERRORS):  # a cut file has no summary
            f.seek(0)  # complete_prefix read on: the reader starts at the magic
            summary = make_reader(f).get_summary()
            for r in [*summary.schemas.values(), *summary.channels.values()]:
                copier.add(r)
            copier.damaged_attachments = set(damaged_attachments(f, summary))
        f.seek(0)
        records = StreamReader(_Bounded(f, keep), emit_chunks=True).records
        damaged = 0
        try:
            for r in _until_end(records):
                if isinstance(r, Chunk):
                    try:
                        inner = breakup_chunk(r, validate_crc=True)
                    except Exception:  # CRC mismatch, zstd error, bad inner record
                        damaged += 1
                        continue
                    chunks += 1
                    for x in inner:
                        copier.add(x)
                else:
                    copier.add(r)
            w.metadata(
                fmt.RECOVERED,
                {
                    "source": str(src),
                    "source_bytes": size,
                    "complete_bytes": keep,
                    "messages": copier.messages,
                    "chunks": chunks,
                    "damaged_chunks": damaged,
                    "damaged_attachments": sorted(copier.damaged_attachments),
                },
            )
        finally:
            w.close()
    if w.stopped:
        raise RecordingError(f"cannot write {dst}: {w.stopped} (it holds what came before)")
    return copier.messages, chunks


def _until_end(records):
    """The records, stopping quietly at the end of the complete prefix."""
    try:
        yield from records
    except EndOfFile:
        return
    except (McapError, struct.error, ValueError) as e:
        raise RecordingError(f"unreadable MCAP record before the cut: {e}") from None
