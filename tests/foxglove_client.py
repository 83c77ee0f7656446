"""A small client of the Foxglove WebSocket protocol (github.com/foxglove/ws-protocol,
docs/spec.md), for the tests and benches of ``qddhand view``: it negotiates the subprotocol,
keeps the server info and the advertised channels, subscribes by topic and decodes binary
message data (JSON channels). Every receive has a timeout."""

from __future__ import annotations

import json
import re
import struct
import time
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import ClientConnection, connect

#: What foxglove-sdk servers speak: the protocol of ``foxglove.websocket.v1`` under its new
#: name (they refuse a client offering only the old one); offered first, the old one second.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01  # binary opcode: uint32 subscription id, uint64 log time ns, payload
_HEADER = struct.Struct("<BIQ")
#: foxglove-sdk 0.30 can refuse a subscription sent right after the channel's advertisement
#: with this status; the client then subscribes again.
_UNKNOWN = re.compile(r"Unknown channel ID: (\d+)")


@dataclass(frozen=True)
class Message:
    topic: str
    log_time_ns: int
    data: Any  # the JSON payload, decoded


class FoxgloveClient:
    """One connection to a Foxglove WebSocket server on 127.0.0.1."""

    def __init__(
        self, port: int, timeout_s: float = 10.0, subprotocols: tuple[str, ...] = SUBPROTOCOLS
    ) -> None:
        self.ws: ClientConnection = connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=list(subprotocols),
            open_timeout=timeout_s,
            max_size=None,
            compression=None,
            proxy=None,  # loopback only, whatever the environment says
            legacy=True,  # the connection itself, closed by close()
        )
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic -> its advertisement
        self.topics: dict[int, str] = {}  # subscription id -> topic
        self.statuses: list[dict] = []  # status messages, in order
        self.resubscribed = 0

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def receive(self, timeout_s: float) -> Message | None:
        """The next frame: a data message, or None for a control message (server info and
        advertisements are kept) or when nothing arrives within ``timeout_s``."""
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                self.channels |= {c["topic"]: c for c in msg["channels"]}
            elif msg["op"] == "unadvertise":
                gone = set(msg["channelIds"])
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
            elif msg["op"] == "status":
                self.statuses.append(msg)
                self._retry(msg["message"])
            return None
        opcode, sub_id, log_ns = _HEADER.unpack_from(frame)
        assert opcode == MESSAGE_DATA, f"unexpected binary opcode {opcode}"
        return Message(self.topics[sub_id], log_ns, json.loads(frame[_HEADER.size :]))

    def wait_channels(self, topics, timeout_s: float) -> None:
        """Until every topic of ``topics`` is advertised (data messages meanwhile dropped)."""
        deadline = time.monotonic() + timeout_s
        while not set(topics) <= set(self.channels):
            left = deadline - time.monotonic()
            missing = set(topics) - set(self.channels)
            assert left > 0, f"not advertised within {timeout_s:g} s: {sorted(missing)}"
            self.receive(min(left, 0.5))

    def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self.topics)
            self.topics[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _retry(self, status: str) -> None:
        found = _UNKNOWN.fullmatch(status)
        if not found:
            return
        channel_id = int(found.group(1))
        for sub_id, topic in self.topics.items():
            if self.channels.get(topic, {}).get("id") == channel_id:
                time.sleep(0.05)
                sub = {"id": sub_id, "channelId": channel_id}
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
                self.resubscribed += 1

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
