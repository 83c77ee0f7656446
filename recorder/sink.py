"""The file under mcap's writer, and a clean stop when it cannot be written (a full disk).

:class:`Sink` is the stream :class:`mcap.writer.Writer` writes to, its position known. It
holds what the writer writes until :meth:`Sink.fsync` and then writes it whole: the writer
writes a chunk and its message indexes in two writes with Python work between them, and a
disk that filled in between lost the chunk on the disk already (CI: a loaded recorder, a
file at 435 KB cut back to 216). A killed recorder still loses at most what came after its
last durable flush. At each durable flush :meth:`Sink.checkpoint` notes the position and the
writer's summary state; after a failed write :meth:`Sink.rewind` cuts the file back to that
position and gives the writer that state back, so that its ``finish()`` writes a summary
and footer describing exactly what lies before it: a valid file of everything flushed.

The summary needs room when the disk has none: a :class:`Reserve` holds it on the file's
filesystem (an unlinked file, allocated with ``posix_fallocate``: nothing is left behind by
a killed process), grown at each checkpoint as the summary grows (chunk indexes) and
released just before the summary is written. A reserve that cannot grow is a full disk
found early, while the reserve held still covers the summary (it keeps ``SLACK`` over the
estimate).

The writer's summary state lives in mcap 1.x's private fields (``_Writer__...``, name
mangled); ``tests/recorder/test_recorder_disk_full.py`` fills a real tmpfs to check them.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import os
from pathlib import Path

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex, Statistics
from mcap.writer import Writer

#: bytes the reserve holds over the estimated summary (the stop's metadata record, a few
#: chunks' indexes more)
SLACK = 64 * 1024
#: the writer's fields that its summary is written from (copied at each checkpoint;
#: ``summary_offsets`` grows in ``finish()``, which may have failed half-way)
_STATE = (
    "schemas",
    "channels",
    "chunk_indices",
    "metadata_indexes",
    "attachment_indexes",
    "summary_offsets",
)


class Reserve:
    """Disk space held for a file's summary, on the filesystem of ``directory``."""

    def __init__(self, directory: Path) -> None:
        try:
            self._fd: int | None = os.open(directory, os.O_TMPFILE | os.O_RDWR, 0o600)
        except OSError as e:  # a filesystem without O_TMPFILE: a named file, unlinked at once
            if e.errno not in (errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL):
                raise
            name = directory / f".qddhand-reserve-{os.getpid()}-{id(self)}"
            self._fd = os.open(name, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
            os.unlink(name)
        self.size = 0

    def grow(self, size: int) -> None:
        """Hold at least ``size`` bytes (OSError, e.g. ENOSPC, when the disk has not)."""
        if self._fd is not None and size > self.size:
            os.posix_fallocate(self._fd, 0, size)
            self.size = size

    def release(self) -> None:
        """Give the space back (idempotent)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.ftruncate(fd, 0)
            finally:
                os.close(fd)


@dataclasses.dataclass
class _Checkpoint:
    pos: int
    state: dict
    statistics: Statistics


class Sink:
    """A file written whole at a known position, with checkpoints to rewind to.

    Once closed (or after :meth:`discard`) its writes go nowhere: a writer may go on
    registering channels without an error."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.reserve = Reserve(path.parent)
        try:
            self._fd: int | None = os.open(path, os.O_CREAT | os.O_TRUNC | os.O_WRONLY, 0o644)
        except OSError:
            self.reserve.release()
            raise
        self.pos = 0  # bytes written, held ones included
        self._written = 0  # bytes on the file
        self._held: list[bytes] = []
        self._at: _Checkpoint | None = None

    # the stream interface mcap's Writer uses
    def write(self, data: bytes) -> int:
        if self._fd is not None:
            self._held.append(bytes(data))
            self.pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        """Nothing is written before :meth:`fsync`."""

    def fsync(self) -> None:
        """Write what is held, then fsync (OSError, e.g. ENOSPC, part of it written)."""
        if self._fd is None:
            return
        held, self._held = self._held, []
        for data in held:
            view = memoryview(data)
            while view:
                n = os.pwrite(self._fd, view, self._written)
                self._written += n
                view = view[n:]
        os.fsync(self._fd)

    def checkpoint(self, writer: Writer, summary_bytes: int) -> None:
        """Note this position and ``writer``'s summary state (call it once everything written
        is on disk), then grow the reserve to ``summary_bytes`` + SLACK (OSError when the
        disk cannot give it: the checkpoint holds, the reserve as it was)."""
        assert not self._held, "checkpoint after fsync"
        stats = _get(writer, "statistics")
        self._at = _Checkpoint(
            self.pos,
            {k: copy.copy(_get(writer, k)) for k in _STATE},
            dataclasses.replace(
                stats, channel_message_counts=copy.copy(stats.channel_message_counts)
            ),
        )
        self.reserve.grow(summary_bytes + SLACK)

    def rewind(self, writer: Writer) -> Statistics:
        """Cut the file back to the last checkpoint, give ``writer`` its state of then (the
        chunk in progress dropped) and release the reserve; the statistics of then."""
        at = self._at
        assert at is not None, "rewind before any checkpoint"
        self.reserve.release()
        if self._fd is not None:
            os.ftruncate(self._fd, at.pos)
        self.pos = self._written = at.pos
        self._held = []
        for k, v in at.state.items():
            _set(writer, k, copy.copy(v))
        _set(writer, "statistics", dataclasses.replace(at.statistics))
        _set(writer, "record_builder", RecordBuilder())
        _get(writer, "chunk_builder").reset()
        return at.statistics

    def discard(self) -> None:
        """Cut the file back to the last checkpoint for good: later writes go nowhere."""
        if self._fd is not None and self._at is not None:
            os.ftruncate(self._fd, self._at.pos)
        self.close()

    def close(self) -> None:
        """Close the file and release the reserve (idempotent); what was not fsynced is
        not written."""
        self._held = []
        self.reserve.release()
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)


class PackedChunkIndex:
    """A written chunk's index record, serialized: what the writer keeps of each chunk until
    its summary, in about 0.5 KiB instead of a ``ChunkIndex`` and its dict of per-channel
    offsets (2.3 KiB with 25 channels, measured: tests/recorder/test_recorder_index.py; the
    recorder closes a chunk at every 0.5 s flush, so a long session's index grew its RSS
    about 0.27 MiB a minute, now 0.06). Written as is."""

    __slots__ = ("data",)

    def __init__(self, index: ChunkIndex) -> None:
        b = RecordBuilder()
        index.write(b)
        self.data = b.end()

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.data)


def pack_chunk_indexes(writer: Writer) -> None:
    """Replace the writer's chunk indexes written since the last call by
    :class:`PackedChunkIndex` (the summary's bytes are the same)."""
    indexes = _get(writer, "chunk_indices")
    for i in range(len(indexes) - 1, -1, -1):
        if isinstance(indexes[i], PackedChunkIndex):
            break
        indexes[i] = PackedChunkIndex(indexes[i])


def chunks_written(writer: Writer) -> int:
    """How many chunks ``writer`` has written (it closes one whenever it is full)."""
    return len(_get(writer, "chunk_indices"))


def _get(writer: Writer, name: str):
    return getattr(writer, f"_Writer__{name}")


def _set(writer: Writer, name: str, value) -> None:
    setattr(writer, f"_Writer__{name}", value)


def summary_bytes(writer: Writer) -> int:
    """A bound on the size of ``writer``'s summary section and footer, bytes."""
    schemas, channels = _get(writer, "schemas"), _get(writer, "channels")
    indexes = len(_get(writer, "metadata_indexes")) + len(_get(writer, "attachment_indexes"))
    return (
        sum(64 + len(s.name) + len(s.encoding) + len(s.data) for s in schemas.values())
        + sum(64 + len(c.topic) + len(c.message_encoding) for c in channels.values())
        + len(_get(writer, "chunk_indices")) * (96 + 10 * len(channels))
        + 160 * indexes
        + 1024  # statistics (and its per-channel counts), summary offsets, footer
        + 10 * len(channels)
    )


def why(e: OSError) -> str:
    """``e`` in a few words: 'disk full' for ENOSPC/EDQUOT."""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"disk full ({e.strerror})"
    return f"{e.strerror or e}"
