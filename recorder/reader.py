"""Reading recordings: ``open_recording(path)`` checks the file and returns a :class:`Recording`.

A channel outside the built-in contract (a user stream, services.shell.schemas) is read
with the generic type its recorded ``qddhand.<name>`` JSON Schema describes
(``ChannelInfo.user``); one whose schema that type refuses is skipped with a note.

Only complete files are opened (``make_reader``, which raises at once on a truncated file:
docs/design.md §9); a truncated one raises :class:`RecordingError` pointing to
``qddhand recover``, which salvages its complete chunks (recorder.salvage). Messages are
read with each chunk's CRC checked: a damaged chunk, or a damaged summary, is a
RecordingError naming it and pointing to ``recover`` too (recorder.chunks).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Channel, Schema

from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.recorder import format as fmt
from qddhand.recorder.chunks import (
    READ_ERRORS,
    attachment_line,
    damage_line,
    damaged_attachments,
    open_sized,
)
from qddhand.recorder.errors import RecordingError
from qddhand.services.shell.schemas import user_type

MAGIC = b"\x89MCAP0\r\n"


@dataclasses.dataclass(frozen=True)
class ChannelInfo:
    """One recorded key: its message type, schema name and message count; ``user``: a user
    stream's channel (its type built from the recorded schema)."""

    key: str
    msg_type: type
    schema_name: str
    count: int
    user: bool = False


def check_file(path: str | os.PathLike[str]) -> Path:
    """A readable, non-empty file starting with the MCAP magic, else RecordingError."""
    p = Path(path)
    if p.is_dir():
        raise RecordingError(f"{p} is a directory, not an MCAP recording")
    if not p.exists():
        raise RecordingError(f"no such recording: {p}")
    if not p.is_file():
        raise RecordingError(f"{p} is not a regular file")
    try:
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        raise RecordingError(f"cannot read {p}: {e}") from None
    if size == 0:
        raise RecordingError(f"{p} is empty (0 bytes): nothing was ever recorded into it")
    if head != MAGIC:
        raise RecordingError(f"{p} is not an MCAP file (it starts with {head!r})")
    return p


def is_complete(path: Path) -> bool:
    """Whether the file ends with the MCAP magic (a finished writer's footer)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 2 * len(MAGIC):
            return False
        f.seek(-len(MAGIC), os.SEEK_END)
        return f.read() == MAGIC


def _truncated(p: Path, detail: str = "") -> RecordingError:
    return RecordingError(
        f"{p} is truncated or unfinished ({p.stat().st_size} bytes{detail}): the recorder "
        f"did not close it. Salvage its complete chunks with `qddhand recover {p} -o OUT.mcap`"
    )


def check_channel(channel: Channel, schema: Schema | None) -> type:
    """The message type of a channel written by our recorder, else RecordingError."""
    topic = channel.topic
    if channel.message_encoding != fmt.MESSAGE_ENCODING:
        raise RecordingError(
            f"channel {topic!r} has message encoding {channel.message_encoding!r} "
            f"(expected {fmt.MESSAGE_ENCODING!r})"
        )
    if schema is None:
        raise RecordingError(f"channel {topic!r} has no schema")
    if schema.encoding != fmt.SCHEMA_ENCODING:
        raise RecordingError(
            f"channel {topic!r} has schema encoding {schema.encoding!r} "
            f"(expected {fmt.SCHEMA_ENCODING!r})"
        )
    try:
        cls = keys.message_type(topic)
    except ProtoError as e:
        why = keys.retired(topic)
        if why:
            raise OlderSchema(f"channel {topic!r}: a retired key ({why}), skipped") from None
        if schema.name.startswith(fmt.SCHEMA_PREFIX):
            try:
                keys.check_user_suffix(keys.split(topic)[1])
            except ProtoError:
                pass
            else:
                return user_channel(topic, schema)
        raise RecordingError(f"channel {topic!r}: {e}") from None
    if schema.name != fmt.schema_name(cls):
        raise RecordingError(
            f"channel {topic!r} has schema {schema.name!r} (expected {fmt.schema_name(cls)!r})"
        )
    try:
        version = json.loads(schema.data)["properties"]["v"]["const"]
    except (ValueError, KeyError, TypeError):
        version = None
    if type(version) is int and 0 < version < cls.VERSION:
        raise OlderSchema(
            f"channel {topic!r}: schema version {version} (this reader: {cls.VERSION}), skipped"
        )
    if version != cls.VERSION:
        raise RecordingError(
            f"channel {topic!r} was recorded with schema version {version!r}; "
            f"this reader understands version {cls.VERSION}"
        )
    return cls


def user_channel(topic: str, schema: Schema) -> type:
    """The message type of a user stream's channel from its recorded schema
    (services.shell.schemas.user_type); :class:`BadUserSchema` when it refuses it."""
    name = schema.name[len(fmt.SCHEMA_PREFIX) :]
    try:
        data = json.loads(schema.data)
        version = data["properties"]["v"]["const"]
    except (ValueError, KeyError, TypeError):
        raise BadUserSchema(
            f"channel {topic!r}: user schema {schema.name!r} has no version, skipped"
        ) from None
    try:
        return user_type(name, version, data)
    except ProtoError as e:
        raise BadUserSchema(f"channel {topic!r}: user schema refused ({e}), skipped") from None


class SkippedChannel(RecordingError):
    """A channel the reader skips (listed in :attr:`Recording.skipped`), reading the rest."""


class OlderSchema(SkippedChannel):
    """A channel written with an older schema version of its message type: the reader skips
    it (listed in :attr:`Recording.skipped`) and reads the rest of the file."""


class BadUserSchema(SkippedChannel):
    """A user stream's channel whose recorded schema the generic type refuses: skipped."""


class DamagedAttachment(RecordingError):
    """An attachment whose CRC does not match (the message is the whole line)."""


class Recording:
    """A complete qddhand recording (times in ns; log time: recorder.timebase)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with open_sized(path) as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise RecordingError("it has no MCAP summary section")
            if bad := damaged_attachments(f, summary):
                raise DamagedAttachment(attachment_line(path, bad))
            self.metadata: dict[str, dict[str, Any]] = {
                r.name: fmt.decode_metadata(r.metadata) for r in reader.iter_metadata()
            }
            self.attachments: dict[str, bytes] = {a.name: a.data for a in reader.iter_attachments()}
        stats = summary.statistics
        self.channels: dict[str, ChannelInfo] = {}
        self.schemas: dict[str, dict] = {}
        self.skipped: list[str] = []  # why each skipped channel is not read
        for cid, ch in sorted(summary.channels.items()):
            schema = summary.schemas.get(ch.schema_id)
            try:
                cls = check_channel(ch, schema)
            except SkippedChannel as e:
                self.skipped.append(str(e))
                continue
            count = stats.channel_message_counts.get(cid, 0)
            user = not keys.is_builtin(ch.topic)
            self.channels[ch.topic] = ChannelInfo(ch.topic, cls, schema.name, count, user)
            self.schemas[schema.name] = json.loads(schema.data)  # checked by check_channel
        if fmt.SESSION not in self.metadata:
            raise RecordingError(f"it has no {fmt.SESSION!r} metadata record")
        self.message_count: int = stats.message_count
        self.chunk_count: int = stats.chunk_count
        self.start_ns: int = stats.message_start_time if stats.message_count else 0
        self.end_ns: int = stats.message_end_time if stats.message_count else 0
        base = self.session.get("time_base") or {}
        #: Log time of the session's start (recorder.timebase): 0 in lockstep; a realtime
        #: file written before the time base was recorded starts at its first message.
        self.origin_ns: int = base.get("origin_log_ns", 0 if self.lockstep else self.start_ns)

    @property
    def files(self) -> list[Path]:
        """The files read: this one (a split set's splits: recorder.split_set)."""
        return [self.path]

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns

    @property
    def lockstep(self) -> bool:
        return self.session.get("clock", "lockstep") == "lockstep"

    def session_s(self, log_ns: int) -> float:
        """Seconds since the session's start of a log time (control time in lockstep)."""
        return (log_ns - self.origin_ns) / 1e9

    def log_ns(self, session_s: float) -> int:
        """Inverse of :meth:`session_s`."""
        return self.origin_ns + round(session_s * 1e9)

    @property
    def counts(self) -> dict[str, int]:
        return {k: c.count for k, c in self.channels.items()}

    @property
    def user_channels(self) -> list[str]:
        """The channels of user streams (their types from their recorded schemas)."""
        return [k for k, c in self.channels.items() if c.user]

    @property
    def session(self) -> dict[str, Any]:
        return self.metadata[fmt.SESSION]

    @property
    def hand_params(self) -> dict[str, Any]:
        """The recorded hand's parameters ({} in a recording without them)."""
        return self.metadata.get(fmt.HAND_PARAMS) or {}

    @property
    def n_fingers(self) -> int:
        """The recorded hand's finger count (:func:`qddhand.recorder.format.n_fingers`): every
        per-finger array has this many rows."""
        return fmt.n_fingers(self.hand_params)

    @property
    def outcome(self) -> dict[str, Any] | None:
        """The verdict written at finish; None when the session had none (or was salvaged)."""
        return self.metadata.get(fmt.OUTCOME) or None

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[str, int, int, bytes]]:
        """(key, log_time_ns, publish_time_ns, payload) in log-time order (default: every
        channel read, the skipped ones left out), log time in [``start_ns``, ``end_ns``)."""
        wanted = list(self.channels if topics is None else topics)
        with open_sized(self.path) as f:
            try:
                for _, ch, msg in make_reader(f, validate_crcs=True).iter_messages(
                    wanted, starting_at=start_ns, ending_before=end_ns, log_time_order=True
                ):
                    yield ch.topic, msg.log_time, msg.publish_time, msg.data
            except READ_ERRORS as e:
                raise RecordingError(damage_line(self.path, self.session_s, e)) from None

    def decoded(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[str, int, Any]]:
        """(key, log_time_ns, message) with the validating decoder (per-finger arrays of the
        recorded hand's :attr:`n_fingers`); RecordingError if invalid."""
        n = self.n_fingers
        for key, log_ns, _, data in self.messages(topics, start_ns=start_ns, end_ns=end_ns):
            try:
                yield key, log_ns, self.channels[key].msg_type.decode(data, n_fingers=n)
            except ProtoError as e:
                raise RecordingError(f"{self.path}: {key} at {log_ns} ns: {e}") from None


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a complete recording; RecordingError says what is wrong with anything else."""
    p = check_file(path)
    if not is_complete(p):
        raise _truncated(p, ", no MCAP footer")
    try:
        rec = Recording(p)
    except DamagedAttachment:
        raise
    except RecordingError as e:
        raise RecordingError(f"{p} is not a qddhand recording: {e}") from None
    except READ_ERRORS as e:  # it has its footer: bytes changed since
        raise RecordingError(
            f"{p} is damaged: its summary or metadata does not read ({type(e).__name__}: "
            f"{e}). Salvage its intact chunks with `qddhand recover {p} -o OUT.mcap`"
        ) from None
    return rec
