"""Split recordings (``--split-size MB``, ``--split-duration S``, as rosbag2's
``--max-bag-size`` and ``--max-bag-duration``): one session in several complete MCAP files.

Layout: with splitting, the recording ``REC.mcap`` is the directory ``REC/`` holding
``REC_0.mcap``, ``REC_1.mcap``, ... (rosbag2's ``NAME/NAME_N.mcap``; no ``metadata.yaml``:
each file says what it is). Each split is a complete recording of its own: at its head the
session's metadata records (``session`` with its config and graph, ``hand_params``), its
attachments, a ``split`` record and every schema and channel registered so far; its own
``receive_stats`` (what reached this file); the verdict (``outcome``) in the last split only.

The ``split`` record: ``session_id`` (one per session), ``index`` (0, 1, ...) and
``repeated``, the [key, log ns, publish ns] of each message repeated at the split's head:
the last message so far of each latched stream (:func:`latched`), written again (MCAP
sequence 0) so that a split opened alone has each one's last value. A reader of the whole
set (recorder.split_set) leaves them out: its counts and digest are the unsplit file's.

A split ends before the first message that finds the file at ``size_mb`` MB (10^6 bytes)
or more -- the file grows a chunk at a time, so a split may pass the size by up to one chunk
(1 MiB of messages before compression) -- or whose log time is past the split's window of
``duration_s`` (windows laid from the session's start on its time line: control time in
lockstep, so a lockstep session splits at the same ticks on every run).
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from pathlib import Path
from typing import Any

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.errors import RecordingError

#: Message types whose last value holds until the next one (a service's health with its
#: cumulative counts, the verdict, the episode request): repeated at each split's head.
LATCHED = (m.Health, m.Verdict, m.EpisodeRequest)


def latched(key: str) -> bool:
    """Whether ``key`` is a latched stream (a user stream never is)."""
    try:
        return keys.message_type(key) in LATCHED
    except ProtoError:
        return False


def set_dir(path: str | os.PathLike[str]) -> Path:
    """The directory of a split recording asked for as ``path`` (``REC.mcap`` -> ``REC``)."""
    p = Path(path)
    return p.with_suffix("") if p.suffix == ".mcap" else p


def check_free(directory: Path) -> Path:
    """``directory``, unless it holds recordings already (RecordingError: nothing is
    overwritten)."""
    if directory.is_dir() and any(directory.glob("*.mcap")):
        raise RecordingError(
            f"{directory} holds recordings already: remove them or record elsewhere "
            "(a split recording is a directory of its own)"
        )
    return directory


def split_path(directory: Path, index: int) -> Path:
    """Split ``index`` of the set in ``directory``: ``REC/REC_3.mcap``."""
    return directory / f"{directory.name}_{index}.mcap"


@dataclasses.dataclass
class SplitPolicy:
    """When a split ends (module docstring); a limit of 0 is none. ``window_ns``: the log
    time the current split's duration window starts at (None: the session's origin when the
    writer has a time base, else the first message's log time)."""

    size_bytes: int = 0
    duration_ns: int = 0
    window_ns: int | None = None

    def due(self, file_bytes: int, log_ns: int, messages: int) -> bool:
        """Whether the message at ``log_ns`` starts a new split, the current file being
        ``file_bytes`` long with ``messages`` of its own (a split holds at least one)."""
        if self.window_ns is None:
            self.window_ns = log_ns
        late = 0 < self.duration_ns <= log_ns - self.window_ns
        if late:
            self.window_ns += (log_ns - self.window_ns) // self.duration_ns * self.duration_ns
        return messages > 0 and (late or 0 < self.size_bytes <= file_bytes)


class Splitter:
    """The splits of a session being written: where the current one goes, when it ends,
    the latched messages to repeat at the next one's head, the receive stats of those
    closed; ``directory``: as :func:`check_free`."""

    def __init__(self, directory: Path, policy: SplitPolicy) -> None:
        self.dir = check_free(directory)
        self.policy = policy
        self.session_id = uuid.uuid4().hex
        self.index = 0
        self.latest: dict[str, tuple[int, int, bytes]] = {}  # key -> (log, publish ns, data)
        self.closed: dict[str, dict[str, Any]] = {}  # receive_stats of the closed splits
        self._latched: dict[str, bool] = {}

    @property
    def path(self) -> Path:
        return split_path(self.dir, self.index)

    def keep(self, key: str, log_ns: int, publish_ns: int, payload: bytes) -> None:
        """Note a message written: a latched stream's last one is repeated at the next head."""
        is_latched = self._latched.get(key)
        if is_latched is None:
            is_latched = self._latched[key] = latched(key)
        if is_latched:
            self.latest[key] = (log_ns, publish_ns, payload)

    def record(self) -> dict[str, Any]:
        """The current split's ``split`` metadata record."""
        repeated = [[k, log, pub] for k, (log, pub, _) in self.latest.items()]
        return {"session_id": self.session_id, "index": self.index, "repeated": repeated}

    def close(self, stats: dict[str, dict[str, Any]]) -> None:
        """The current split was closed with ``receive_stats`` ``stats``: on to the next."""
        self.closed = merge_stats(self.closed, stats)
        self.index += 1


def merge_stats(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> dict:
    """Two ``receive_stats`` records (writer.ChannelStats.to_dict per key) as one: counts
    summed, first times the earliest, last times and latency the largest."""
    out = {k: dict(v) for k, v in a.items()}
    for key, st in b.items():
        mine = out.setdefault(key, {})
        for field, v in st.items():
            old = mine.get(field)
            if old is None or v is None:
                mine[field] = v if old is None else old
            elif field in ("count", "rejected"):
                mine[field] = old + v
            else:
                mine[field] = min(old, v) if field.startswith("first_") else max(old, v)
    return dict(sorted(out.items()))
