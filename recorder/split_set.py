"""Reading a split recording (recorder.splits) as one session: :func:`open_recordings`.

A session is one recording file, or a split set: a directory of splits (its
``*_N.mcap`` files) or a list of split files. A set must hold every split of one session
once, 0 to the last (a missing one is an error naming it). Its :class:`RecordingSet` reads
like a :class:`~qddhand.recorder.reader.Recording` of the unsplit session: channels and
counts summed over the splits, messages merged in log-time order, the messages repeated at
each split's head (its ``split`` record's ``repeated``) left out of both; metadata of the
first split, the verdict of the last, ``receive_stats`` merged.
"""

from __future__ import annotations

import dataclasses
import heapq
import os
import re
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from qddhand.recorder import format as fmt
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import ChannelInfo, Recording, open_recording
from qddhand.recorder.splits import merge_stats

_SPLIT_FILE = re.compile(r".+_(\d+)\.mcap")

RecordingPath = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


def open_recordings(path: RecordingPath) -> Recording:
    """A recording file, or the split set of a directory or of a list of files (one file:
    that recording); RecordingError says what is wrong."""
    paths = [path] if isinstance(path, str | os.PathLike) else list(path)
    if not paths:
        raise RecordingError("no recording given")
    if len(paths) == 1 and not Path(paths[0]).is_dir():
        return open_recording(paths[0])
    if len(paths) == 1:
        return RecordingSet(Path(paths[0]), _dir_files(Path(paths[0])))
    dirs = [p for p in paths if Path(p).is_dir()]
    if dirs:
        raise RecordingError(f"{dirs[0]} is a directory: give one split set's directory alone")
    files = [Path(p) for p in paths]
    return RecordingSet(files[0].parent, files)


def _dir_files(directory: Path) -> list[Path]:
    files = sorted(p for p in directory.iterdir() if _SPLIT_FILE.fullmatch(p.name))
    if not files:
        raise RecordingError(
            f"{directory} is a directory without a split recording (no {directory.name}_0.mcap,"
            f" {directory.name}_1.mcap, ...)"
        )
    return files


def _parts(files: list[Path]) -> list[Recording]:
    """The splits of ``files`` in index order: one session's, each once, none missing."""
    parts: dict[int, Recording] = {}
    session_id = None
    for f in files:
        rec = open_recording(f)
        split = rec.metadata.get(fmt.SPLIT)
        if not isinstance(split, dict) or type(split.get("index")) is not int:
            raise RecordingError(f"{f} is not a split (no {fmt.SPLIT!r} record): open it alone")
        i, sid = split["index"], split.get("session_id")
        session_id = sid if session_id is None else session_id
        if sid != session_id:
            raise RecordingError(f"{f} is a split of another session than {files[0]}")
        if i in parts:
            raise RecordingError(f"{parts[i].path} and {f} are both split {i} of one session")
        parts[i] = rec
    want = range(max(parts) + 1)
    gone = [i for i in want if i not in parts]
    if gone:
        where = parts[max(parts)].path
        name = re.sub(r"_\d+\.mcap$", f"_{gone[0]}.mcap", where.name)
        raise RecordingError(
            f"split {gone[0]} of the set is missing: {where.parent / name} (it holds splits "
            f"{', '.join(map(str, sorted(parts)))} of 0 .. {max(parts)})"
        )
    return [parts[i] for i in want]


def _repeated(part: Recording) -> list[tuple[str, int, int]]:
    """(key, log ns, publish ns) of the messages repeated at ``part``'s head."""
    return [tuple(r) for r in (part.metadata.get(fmt.SPLIT) or {}).get("repeated", [])]


class RecordingSet(Recording):
    """A split set read as one session (module docstring); ``parts``: its splits in order;
    ``path``: its directory (a list's: the first file's)."""

    def __init__(self, path: Path, files: list[Path]) -> None:
        self.path = path
        self.parts = _parts(files)
        first, last = self.parts[0], self.parts[-1]
        self.metadata = {}
        for part in self.parts:
            for name, d in part.metadata.items():
                self.metadata.setdefault(name, d)
        self.metadata.pop(fmt.SPLIT)
        self.metadata.pop(fmt.OUTCOME, None)
        if fmt.OUTCOME in last.metadata:
            self.metadata[fmt.OUTCOME] = last.metadata[fmt.OUTCOME]
        stats: dict = {}
        for part in self.parts:
            stats = merge_stats(stats, part.metadata.get(fmt.RECEIVE_STATS) or {})
        self.metadata[fmt.RECEIVE_STATS] = stats
        self.attachments = first.attachments
        self.channels: dict[str, ChannelInfo] = {}
        self.schemas = {}
        self.skipped = []
        self.message_count = 0
        for part in self.parts:
            self.schemas.update(part.schemas)
            self.skipped += [why for why in part.skipped if why not in self.skipped]
            repeats = Counter(key for key, *_ in _repeated(part))
            self.message_count += part.message_count - sum(repeats.values())
            for key, ch in part.channels.items():
                n = (
                    ch.count
                    - repeats[key]
                    + (self.channels[key].count if key in self.channels else 0)
                )
                self.channels[key] = dataclasses.replace(ch, count=n)
        self.chunk_count = sum(p.chunk_count for p in self.parts)
        spans = [p for p in self.parts if p.message_count]
        self.start_ns = min((p.start_ns for p in spans), default=0)
        self.end_ns = max((p.end_ns for p in spans), default=0)
        self.origin_ns = first.origin_ns

    @property
    def files(self) -> list[Path]:
        return [p.path for p in self.parts]

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[str, int, int, bytes]]:
        """As :meth:`Recording.messages`, over every split (their repeats left out)."""
        wanted = list(self.channels if topics is None else topics)

        def read(part: Recording) -> Iterator[tuple[str, int, int, bytes]]:
            repeats = set(_repeated(part))
            mine = [k for k in wanted if k in part.channels]
            for msg in part.messages(mine, start_ns=start_ns, end_ns=end_ns):
                if repeats and msg[:3] in repeats:
                    repeats.discard(msg[:3])
                    continue
                yield msg

        inside = [
            p
            for p in self.parts
            if p.message_count
            and any(k in p.channels for k in wanted)
            and (start_ns is None or p.end_ns >= start_ns)
            and (end_ns is None or p.start_ns < end_ns)
        ]
        yield from merge_in_time((p.start_ns, read(p)) for p in inside)


def merge_in_time(
    sources: Iterable[tuple[int, Iterator[tuple[str, int, int, bytes]]]],
) -> Iterator[tuple[str, int, int, bytes]]:
    """Messages of several log-time ordered sources, each (its first log ns, its messages),
    in log-time order (ties: the earlier source first). A source is opened only once the
    messages reach its first log time, so a long set never has every file open at once."""
    waiting = sorted(((start, i, it) for i, (start, it) in enumerate(sources)), key=lambda s: s[:2])
    heap: list = []
    nxt = 0
    while True:
        while nxt < len(waiting) and (not heap or waiting[nxt][0] <= heap[0][0]):
            _, i, it = waiting[nxt]
            nxt += 1
            first = next(it, None)
            if first is not None:
                heapq.heappush(heap, (first[1], i, first, it))
        if not heap:
            return
        _, i, msg, it = heapq.heappop(heap)
        yield msg
        following = next(it, None)
        if following is not None:
            heapq.heappush(heap, (following[1], i, following, it))
