"""What makes an MCAP file a qddhand recording (docs/design.md §6), shared by writer and reader.

- one channel per Zenoh key, topic = the key, message encoding ``msgpack``;
- one schema per message type, encoding ``jsonschema``, name ``qddhand.<NAME>``, data the
  type's ``json_schema()`` as JSON (its ``v`` property is the schema version); a user
  stream's channel (a key outside the built-in contract, recorder.user_streams) has the same
  form, its schema the one its publisher served (services.shell.schemas);
- log time = the message's control time ``t_ns``; publish time = wall clock ns (see writer);
- metadata records map str -> str; every value is JSON text (``"press"``, ``0``, ``{...}``);
- every per-finger array has one row per finger of the recorded hand (:func:`n_fingers`);
- a split recording (recorder.splits) is a directory of such files, each with a ``split``
  record naming its session and index and the latched messages repeated at its head.
"""

from __future__ import annotations

import json
from typing import Any

from qddhand.hand_model.params import DEFAULT_PARAMS

#: the recording's own layout (channels, schemas, metadata records above), in the session
#: record as ``recording_format``; a change a reader must know about raises it (CHANGELOG.md)
RECORDING_FORMAT = 1
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "msgpack"
PROFILE = ""
SCHEMA_PREFIX = "qddhand."
# Metadata record names.
SESSION = "session"
HAND_PARAMS = "hand_params"
OUTCOME = "outcome"
RECEIVE_STATS = "receive_stats"
RECOVERED = "recovered"
SPLIT = "split"
#: a recording finished early because it could not be written (a full disk: recorder.sink)
STOPPED = "stopped"


def schema_name(msg_type: type) -> str:
    return SCHEMA_PREFIX + msg_type.NAME


def schema_data(msg_type: type) -> bytes:
    return json.dumps(msg_type.json_schema(), sort_keys=True).encode()


def n_fingers(hand_params: Any) -> int:
    """The finger count of a ``hand_params`` record: its fingers, else (a record that does
    not list them, or none) the paper's hand's."""
    fingers = hand_params.get("fingers") if isinstance(hand_params, dict) else None
    return len(fingers) if isinstance(fingers, list) and fingers else DEFAULT_PARAMS.n_fingers


def encode_metadata(d: dict[str, Any]) -> dict[str, str]:
    """A JSON-able dict -> an MCAP metadata map (each value as JSON text)."""
    return {str(k): json.dumps(v, sort_keys=True, default=str) for k, v in d.items()}


def decode_metadata(m: dict[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_metadata`; a value that is not JSON stays a string."""
    out: dict[str, Any] = {}
    for k, v in m.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out
