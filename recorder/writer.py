"""Writing recordings: a durable chunked MCAP file and the session writer of the recorder.

Durability: :meth:`McapOut.flush` closes the chunk in progress, writes it with its message
indexes and ``fsync``s the file; so does every chunk the writer closes when it is full (a
backlog drained in a burst). Everything written before a flush survives a kill or a
crash and is salvaged by ``qddhand recover``; what a killed recorder loses is bounded by the
flush period (the recorder flushes every 0.5 s) or one chunk, plus its receive queue. A
write that fails (a full disk) finishes the file at the last flush, summary and index written
(recorder.sink): :attr:`McapOut.stopped` says why, and the file stays valid.

Publish time of a message (wall ns): the Zenoh sample's timestamp when the session adds one,
else the payload's ``wall_ns`` field (health messages), else the receive wall time.
"""

from __future__ import annotations

import os
import subprocess
import time
from importlib import metadata as pkg_metadata
from pathlib import Path
from typing import Any

from mcap.records import Statistics
from mcap.writer import CompressionType, Writer

from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.recorder import format as fmt
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.sink import Sink, chunks_written, pack_chunk_indexes, summary_bytes, why
from qddhand.recorder.splits import SplitPolicy, Splitter, merge_stats, set_dir
from qddhand.recorder.timebase import TimeBase

CHUNK_SIZE = 1 << 20  # bytes of uncompressed chunk data before a chunk is closed
PACKAGES = ("qddhand", "eclipse-zenoh", "mcap", "pybullet", "numpy", "msgpack")


class McapOut:
    """One MCAP file being written: chunked, zstd, one channel per topic, durable flushes.

    A failed write finishes the file at the last flush (:meth:`_stop`): :attr:`stopped`
    says why ('' while it records), :attr:`kept` what the file holds; later writes are
    dropped."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._sink = Sink(self.path)
        except OSError as e:
            raise RecordingError(f"cannot create recording {self.path}: {e}") from None
        self._w = Writer(self._sink, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self.channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.count = 0  # messages written (repeats aside)
        self.closed = False
        self.stopped = ""
        self.kept: Statistics | None = None
        self._chunks = 0  # chunks written at the last checkpoint
        try:
            self._w.start(profile=fmt.PROFILE, library=f"qddhand {_version('qddhand')}")
            self._sink.fsync()
            self._sink.checkpoint(self._w, summary_bytes(self._w))
        except OSError as e:
            self._sink.close()
            raise RecordingError(f"cannot create recording {self.path}: {e}") from None

    def _write(self, fn, *args):
        """``fn(*args)`` of the writer; a failed write stops the file (:meth:`_stop`) and
        ``fn`` runs again on the stopped file, whose writes go nowhere (a registration still
        returns its id)."""
        try:
            return fn(*args)
        except OSError as e:
            self._stop(e)
            return fn(*args)

    def _stop(self, e: OSError) -> None:
        """Finish the file at the last flush after the failed write ``e``: cut back to it,
        a ``stopped`` metadata record, the summary and footer (into the space the sink
        reserved); without even that room, the file is left at the flush, for ``recover``."""
        self.stopped, self.closed = why(e), True
        try:
            self.kept = kept = self._sink.rewind(self._w)
            record = {
                "reason": self.stopped,
                "messages": kept.message_count,
                "end_log_ns": kept.message_end_time if kept.message_count else None,
            }
            self._w.add_metadata(fmt.STOPPED, fmt.encode_metadata(record))
            self._w.finish()
            self._sink.fsync()
        except OSError as e2:
            self._sink.discard()
            self.stopped += f"; its summary could not be written either ({why(e2)})"
        finally:
            self._sink.close()

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        """The id of this schema, registered on first use."""
        k = (name, encoding, data)
        sid = self._schemas.get(k)
        if sid is None:
            sid = self._schemas[k] = self._write(self._w.register_schema, name, encoding, data)
        return sid

    def channel(self, topic: str, schema_id: int, encoding: str = fmt.MESSAGE_ENCODING) -> int:
        """Register the channel of ``topic`` (once) and return its id."""
        cid = self.channels.get(topic)
        if cid is None:
            cid = self._write(self._w.register_channel, topic, encoding, schema_id)
            self.channels[topic] = cid
            self._seq[cid] = 0
        return cid

    def message(
        self, cid: int, log_time_ns: int, publish_time_ns: int, data: bytes, repeat: bool = False
    ) -> None:
        """Append a message; ``repeat``: a latched message repeated at a split's head
        (recorder.splits), with sequence 0 (the others count from 1 per channel)."""
        if self.stopped:
            return
        seq = 0
        if not repeat:
            seq = self._seq[cid] = self._seq[cid] + 1
            self.count += 1
        self._write(self._w.add_message, cid, log_time_ns, data, publish_time_ns, seq)
        if self._chunks != chunks_written(self._w) and not self.stopped:
            self._durable()  # the writer closed a full chunk: a disk full later keeps it

    @property
    def size(self) -> int:
        """Bytes in the file so far (it grows a chunk at a time)."""
        return self._sink.tell()

    def metadata(self, name: str, d: dict[str, Any]) -> None:
        """A metadata record; values are stored as JSON text (recorder.format)."""
        self.metadata_raw(name, fmt.encode_metadata(d))

    def metadata_raw(self, name: str, m: dict[str, str]) -> None:
        """A metadata record copied verbatim (str -> str)."""
        if not self.stopped:
            self._write(self._w.add_metadata, name, m)

    def attachment(self, name: str, data: bytes, media_type: str = "", log_time_ns: int = 0):
        media_type = media_type or _media_type(name)
        if not self.stopped:
            args = (time.time_ns(), log_time_ns, name, media_type, data)
            self._write(self._w.add_attachment, *args)

    def flush(self) -> None:
        """Close the current chunk and fsync: everything so far is on disk and salvageable
        (the point a failed write later cuts the file back to)."""
        if self.stopped:
            return
        try:
            self._w.flush()
        except OSError as e:
            self._stop(e)
            return
        self._durable()

    def _durable(self) -> None:
        """fsync, then note the point a failed write later cuts the file back to (the new
        chunks' indexes packed first)."""
        pack_chunk_indexes(self._w)
        try:
            self._sink.fsync()
            self._sink.checkpoint(self._w, summary_bytes(self._w))
        except OSError as e:
            self._stop(e)
        self._chunks = chunks_written(self._w)

    def close(self) -> None:
        """Write the summary and footer, fsync and close (idempotent); when that fails,
        finish at the last flush (:attr:`stopped`)."""
        if self.closed:
            return
        try:
            self._w.finish()
            self._sink.fsync()
        except OSError as e:
            self._stop(e)
        self.closed = True
        self._sink.close()


class ChannelStats:
    """Receive statistics of one key (wall ns); written as the ``receive_stats`` record.

    ``count`` recorded messages, ``rejected`` payloads skipped (not msgpack, no valid
    ``t_ns``, a stamp outside the session's time base, wrong schema version, too large, or a
    key outside the contract: a user stream without a valid schema, or one whose parking
    overflowed, recorder.user_streams), ``first/last_receive_wall_ns``, ``first/last_log_ns`` (the
    stream's span on the recording's timeline), ``max_latency_ns`` = max(receive - publish) over the
    messages whose publish time came from the sender (None when none did).
    """

    __slots__ = ("count", "first_log", "first_rx", "last_log", "last_rx", "max_latency", "rejected")

    def __init__(self) -> None:
        self.count = 0
        self.rejected = 0
        self.first_rx: int | None = None
        self.last_rx: int | None = None
        self.first_log: int | None = None
        self.last_log: int | None = None
        self.max_latency: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "count": self.count,
            "rejected": self.rejected,
            "first_receive_wall_ns": self.first_rx,
            "last_receive_wall_ns": self.last_rx,
            "first_log_ns": self.first_log,
            "last_log_ns": self.last_log,
            "max_latency_ns": self.max_latency,
        }


class SessionWriter:
    """The recording of one session: metadata and attachments first, messages, outcome last.

    ``metadata`` maps record names to JSON-able dicts (e.g. ``session``, ``hand_params``);
    the ``session`` record is completed with package versions, git revision, start time and
    ``time_base``. ``time_base`` turns ``t_ns`` into log time and admits stamps
    (recorder.timebase); None: log time = ``t_ns``, every stamp admitted (synthetic files).
    ``split``: write a split recording into the directory ``splits.set_dir(path)``, each
    split ending by this policy (recorder.splits); :attr:`stats` are the current file's.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: dict[str, dict],
        attachments: list[tuple[str, bytes]] = (),  # type: ignore[assignment]
        time_base: TimeBase | None = None,
        split: SplitPolicy | None = None,
    ) -> None:
        self.time_base = time_base
        self.n_fingers = fmt.n_fingers(metadata.get(fmt.HAND_PARAMS))
        self.splitter: Splitter | None = None
        if split is not None:
            if split.window_ns is None and time_base is not None:
                split.window_ns = time_base.origin_ns
            self.splitter = Splitter(set_dir(path), split)
        self.path = Path(path) if self.splitter is None else self.splitter.dir
        self.stats: dict[str, ChannelStats] = {}
        self._types: dict[str, type | None] = {}
        self._refused: dict[str, str] = {}  # user stream -> why it has no type
        self.last_tick = 0
        self.last_t_ns = 0
        self.finished = False
        session = {**metadata.get(fmt.SESSION, {}), **environment()}
        if time_base is not None:
            session["time_base"] = time_base.to_dict()
        self._records = {fmt.SESSION: session}
        self._records.update((n, d) for n, d in metadata.items() if n != fmt.SESSION)
        self._attachments = list(attachments)
        self._open()

    def _open(self) -> None:
        """Start the file (the next split): the metadata records and attachments; a split's
        ``split`` record, every channel so far and the latched messages repeated."""
        sp = self.splitter
        self.out = McapOut(self.path if sp is None else sp.path)
        for name, d in self._records.items():
            self.out.metadata(name, d)
        for name, data in self._attachments:
            self.out.attachment(name, data)
        if sp is not None:
            self.out.metadata(fmt.SPLIT, sp.record())
            for key, cls in self._types.items():
                if cls is not None:
                    self._channel(key, cls)
            for key, (log_ns, pub_ns, data) in sp.latest.items():
                self.out.message(self.out.channels[key], log_ns, pub_ns, data, repeat=True)
        self.out.flush()
        if self.out.stopped:
            raise RecordingError(f"cannot record into {self.path}: {self.out.stopped}")

    @property
    def stopped(self) -> str:
        """Why the file was finished early ('' while it records): :attr:`McapOut.stopped`."""
        return self.out.stopped

    def _channel(self, key: str, cls: type) -> None:
        sid = self.out.schema(fmt.schema_name(cls), fmt.SCHEMA_ENCODING, fmt.schema_data(cls))
        self.out.channel(key, sid)

    def _stats(self, key: str) -> ChannelStats:
        st = self.stats.get(key)
        if st is None:
            st = self.stats[key] = ChannelStats()
        return st

    def _type(self, key: str) -> type | None:
        """The message type of ``key`` (None outside the contract and no user stream's
        registered), registering its channel."""
        if key in self._types:
            return self._types[key]
        try:
            cls = keys.message_type(key)
        except ProtoError:
            cls = None
        else:
            self._channel(key, cls)
        self._types[key] = cls
        return cls

    def register(self, key: str, cls: type) -> None:
        """Record user stream ``key`` (outside the built-in contract) with message type
        ``cls`` (services.shell.schemas.user_type): its schema ``qddhand.<NAME>`` (encoding
        jsonschema, data its ``json_schema()``) and channel, as a built-in stream's. A key
        of the contract, or one registered already, is refused (RecordingError)."""
        if keys.is_builtin(key):
            raise RecordingError(f"{key!r} is a stream of the wire contract, not a user stream")
        if self._types.get(key) is not None:
            raise RecordingError(f"user stream {key!r} is registered already")
        self._channel(key, cls)
        self._types[key] = cls
        self._refused.pop(key, None)

    def registered(self, key: str) -> bool:
        """Whether ``key`` has a message type: a built-in stream or a registered user one."""
        return self._type(key) is not None

    def refuse(self, key: str, why: str) -> None:
        """Note why user stream ``key`` has no type (what :meth:`record` answers for it)."""
        self._refused[key] = why

    def reject(self, key: str, n: int = 1) -> None:
        """Count ``n`` payloads of ``key`` skipped before reaching :meth:`record`."""
        self._stats(key).rejected += n

    def write(
        self,
        key: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        *,
        receive_ns: int | None = None,
        sender_time: bool = True,
    ) -> None:
        """Append one message (no validation). ``receive_ns``: receive wall ns (default now);
        ``sender_time``: whether ``publish_time_ns`` came from the sender (latency stats)."""
        if self._type(key) is None:
            raise RecordingError(f"no message type is published on {key!r}")
        rx = time.time_ns() if receive_ns is None else receive_ns
        if (sp := self.splitter) is not None:
            if sp.policy.due(self.out.size, log_time_ns, self.out.count):
                self._roll()
            sp.keep(key, log_time_ns, publish_time_ns, payload)
        self.out.message(self.out.channels[key], log_time_ns, publish_time_ns, payload)
        st = self._stats(key)
        st.count += 1
        if st.first_rx is None:
            st.first_rx, st.first_log, st.last_log = rx, log_time_ns, log_time_ns
        st.last_rx = rx
        st.first_log = min(st.first_log, log_time_ns)
        st.last_log = max(st.last_log, log_time_ns)
        if sender_time and (st.max_latency is None or rx - publish_time_ns > st.max_latency):
            st.max_latency = rx - publish_time_ns

    def record(self, key: str, payload: bytes, receive_ns: int, publish_ns: int | None) -> str:
        """Record a received payload if it validates against its message declaration, with
        the hand's :attr:`n_fingers` rows (so a recording holds only valid messages, and
        only those of its hand; a registered user stream's against its schema, by the
        generic validator of services.shell.schemas); returns "" when written, else why it was
        skipped (and counts it). A stream published on two keys is filed on one channel
        (``keys.recorded``: lockstep's ``encoder/between`` on ``encoder``)."""
        key = keys.recorded(key)
        cls = self._type(key)
        if cls is None:
            self._stats(key).rejected += 1
            why = self._refused.get(key)
            return (
                f"key outside the wire contract ({why})"
                if why
                else ("key outside the wire contract")
            )
        try:
            msg = cls.decode(payload, n_fingers=self.n_fingers)
        except ProtoError as e:
            self._stats(key).rejected += 1
            return str(e)
        t_ns = msg.t_ns
        log_ns = t_ns
        if (base := self.time_base) is not None:
            why = base.admit(t_ns, base.now_ns())
            if why:
                self._stats(key).rejected += 1
                return why
            log_ns = base.log_ns(t_ns)
        if t_ns > self.last_t_ns:
            self.last_t_ns = t_ns
            self.last_tick = msg.tick
        sender = publish_ns is not None
        if not sender:
            wall = getattr(msg, "wall_ns", None)
            sender = wall is not None
            publish_ns = wall if sender else receive_ns
        self.write(key, payload, log_ns, publish_ns, receive_ns=receive_ns, sender_time=sender)
        return ""

    def flush(self) -> None:
        self.out.flush()

    def finish(self, outcome: dict | None) -> None:
        """Write ``outcome`` ({} when none) and ``receive_stats``, then summary and footer."""
        if self.finished:
            return
        self.finished = True
        self._close(outcome or {})

    def _close(self, outcome: dict | None) -> None:
        """End the file: ``outcome`` (None: none, a split the session goes on after), the
        file's ``receive_stats``, summary and footer."""
        try:
            if outcome is not None:
                self.out.metadata(fmt.OUTCOME, outcome)
            self.out.metadata(fmt.RECEIVE_STATS, self._file_stats())
        finally:
            self.out.close()

    def _roll(self) -> None:
        """End the current split and start the next one (recorder.splits)."""
        self._close(None)
        self.splitter.close(self._file_stats())
        self.stats = {}
        self._open()

    def _file_stats(self) -> dict[str, dict[str, Any]]:
        return {k: st.to_dict() for k, st in sorted(self.stats.items())}

    def totals(self) -> dict[str, dict[str, Any]]:
        """The session's receive stats per key (every split's, merged)."""
        if self.splitter is None:
            return self._file_stats()
        return merge_stats(self.splitter.closed, self._file_stats())

    def counts(self) -> dict[str, int]:
        """Recorded messages per key (the whole session's)."""
        return {k: st["count"] for k, st in self.totals().items()}

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish(None)


def environment() -> dict[str, Any]:
    """Package versions, git revision (best effort) and start wall time of this process."""
    now = time.time_ns()
    return {
        "recording_format": fmt.RECORDING_FORMAT,
        "versions": {p: _version(p) for p in PACKAGES},
        "git_revision": _git_revision(),
        "start_wall_ns": now,
        "start_wall_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(now / 1e9)),
    }


def _version(package: str) -> str | None:
    try:
        return pkg_metadata.version(package)
    except pkg_metadata.PackageNotFoundError:
        return None


def _git_revision() -> str | None:
    try:
        r = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=2,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    rev = r.stdout.strip()
    return rev if r.returncode == 0 and rev else None


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json"}.get(
        suffix, "application/octet-stream"
    )
