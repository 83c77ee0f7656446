"""The recorder's user streams (issue 27): keys outside the built-in contract whose
publisher serves their message type's schema (services.shell.schemas).

The first sample of such a key asks its schema (once per key, :class:`SchemaClient`, never
blocking the recorder's loop) and parks the key's samples, at most ``PARK`` of them (more are
refused and counted as rejected). When the schema arrives the key is registered with the
writer (schema ``qddhand.<name>``, encoding jsonschema, like a built-in stream's) and its
parked samples are recorded, in order, with their receive times, then every later one; each
is validated against the schema like any message (SessionWriter.record). No valid schema
within ``SCHEMA_TIMEOUT_S``: the key is refused, its parked samples and every later one are
rejected and counted as for an undeclared key, with one log line for the key.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.writer import SessionWriter
from qddhand.services.shell.schemas import SchemaAnswer

#: Samples parked per user stream while its schema is awaited; more are refused.
PARK = 4096
#: (key, payload, receive wall ns, publish ns or None) -> None: record a released sample.
Write = Callable[[str, bytes, int, "int | None"], None]


class Asker(Protocol):
    """What :class:`UserStreams` needs of a schema client (SchemaClient, or a test's)."""

    pending: int

    def ask(self, key: str) -> bool: ...
    def poll(self) -> list[SchemaAnswer]: ...


class UserStreams:
    """User streams of one recording (module docstring). ``refused(key, n, why)``: called once
    per refused key with the number of its parked samples now rejected (the recorder counts
    and logs them); ``registered(key, cls)``: once per key recorded."""

    def __init__(
        self,
        writer: SessionWriter,
        client: Asker,
        *,
        park: int = PARK,
        refused: Callable[[str, int, str], None] | None = None,
        registered: Callable[[str, type], None] | None = None,
    ) -> None:
        self.writer = writer
        self.client = client
        self.park = park
        self._refused_cb = refused
        self._registered_cb = registered
        self._parked: dict[str, list[tuple[bytes, int, int | None]]] = {}
        self.refused: dict[str, str] = {}  # key -> why
        self.types: dict[str, type] = {}  # key -> its user type

    @property
    def waiting(self) -> int:
        """User streams whose schema is still awaited."""
        return len(self._parked)

    def parks(self, key: str) -> bool:
        """Whether a sample of ``key`` (a recorded key, ``keys.recorded``) goes to
        :meth:`take`: a hand key outside the contract with no type yet, not refused."""
        if self.writer.registered(key):  # the common case first: a built-in stream
            return False
        if key in self._parked:
            return True
        if key in self.refused:
            return False
        try:
            keys.split(key)
        except ProtoError:  # not a hand key at all: the writer refuses it
            return False
        return True

    def take(self, key: str, payload: bytes, receive_ns: int, publish_ns: int | None) -> str:
        """Park a sample of ``key`` until its schema is known (asking it on the first);
        "" when parked, else why it was refused (counted by the writer)."""
        box = self._parked.get(key)
        if box is None:
            box = self._parked[key] = []
            self.client.ask(key)
        if len(box) >= self.park:
            self.writer.reject(key)
            return f"user stream {key}: {self.park} samples parked awaiting its schema, refused"
        box.append((payload, receive_ns, publish_ns))
        return ""

    def poll(self, write: Write) -> None:
        """Handle the schemas answered since the last poll: record the parked samples of
        each key registered (through ``write``), reject those of each key refused."""
        for a in self.client.poll():
            self._settle(a, write)

    def _settle(self, a: SchemaAnswer, write: Write) -> None:
        box = self._parked.pop(a.key, [])
        if a.msg_type is not None:
            try:
                self.writer.register(a.key, a.msg_type)
            except RecordingError as e:
                a = SchemaAnswer(a.key, None, str(e))
            else:
                self.types[a.key] = a.msg_type
                if self._registered_cb is not None:
                    self._registered_cb(a.key, a.msg_type)
                for payload, rx, pub in box:
                    write(a.key, payload, rx, pub)
                return
        self.refused[a.key] = a.why
        self.writer.refuse(a.key, a.why)
        self.writer.reject(a.key, len(box))
        if self._refused_cb is not None:
            self._refused_cb(a.key, len(box), a.why)

    def settle(self, write: Write, wait: Callable[[], bool]) -> None:
        """At the end of a session: poll until no schema is awaited any more or ``wait()``
        says to stop waiting (it sleeps a moment and returns False past its deadline); the
        keys still waiting then are refused."""
        while self._parked:
            self.poll(write)
            if not self._parked or not wait():
                break
        for key in list(self._parked):
            self._settle(SchemaAnswer(key, None, "the session ended before its schema"), write)
