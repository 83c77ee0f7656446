"""Every Zenoh key expression of the system; no key string is written anywhere else.

All keys live under ``hand/{hand_id}/`` so several hands share one Zenoh network.

User streams (issue 27): a user may publish a message type of their own (declared with
``proto.message.message``) on a key under ``hand/{id}/`` outside the built-in contract
(:func:`user_stream`, e.g. ``hand/h0/slip/estimate``); its publisher serves the type's JSON
Schema on a queryable at :func:`schema` of the stream's suffix,
``hand/{id}/@schema/{suffix}`` (services.shell.schemas), which readers (the recorder, the
viewer) ask once per key. ``@schema`` is a verbatim chunk: Zenoh's wildcards never match a
chunk starting with ``@``, so no subscription or query on ``hand/{id}/**`` (the recorder's,
the viewer's) ever matches a schema key, and no stream can be published on one (a user
suffix holds no ``@``).
"""

from __future__ import annotations

import re

from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError

ROOT = "hand"
_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
_SERVICE = re.compile(r"[a-z][a-z0-9_]{0,31}")
_FOC = re.compile(r"foc([0-7])")
#: The verbatim chunk under which user streams' schemas are served (see the module docstring).
SCHEMA = "@schema"
#: A user stream's suffix: 1 to 8 chunks of [A-Za-z0-9_-], at most 128 characters.
_USER_SUFFIX = re.compile(r"[A-Za-z0-9_-]+(?:/[A-Za-z0-9_-]+){0,7}")
_USER_SUFFIX_MAX = 128


def check_hand_id(hand_id: str) -> str:
    """Validate a hand id (it becomes a key segment)."""
    if not isinstance(hand_id, str) or not _ID.fullmatch(hand_id):
        raise ProtoError(f"hand id must match [A-Za-z0-9_-]{{1,32}} (got {hand_id!r})")
    return hand_id


def hand(hand_id: str) -> str:
    return f"{ROOT}/{check_hand_id(hand_id)}"


def everything(hand_id: str) -> str:
    """Every stream of one hand (what the recorder subscribes to)."""
    return f"{hand(hand_id)}/**"


def rotor(hand_id: str) -> str:
    """Every finger's rotor state, one message per tick (every foc reads its row)."""
    return f"{hand(hand_id)}/rotor"


def encoder(hand_id: str, finger: int) -> str:
    return f"{hand(hand_id)}/finger/{int(finger)}/encoder"


def command(hand_id: str, finger: int) -> str:
    return f"{hand(hand_id)}/finger/{int(finger)}/command"


def encoder_all(hand_id: str) -> str:
    """Encoder readings of every finger the coordinator reads (its one subscription): in
    lockstep those of the impedance ticks, in realtime all of them."""
    return f"{hand(hand_id)}/finger/*/encoder"


def encoder_between(hand_id: str, finger: int) -> str:
    """Lockstep: finger's readings of the ticks between impedance ticks, which the
    coordinator never reads; on their own key so its subscription does not receive them
    (docs/design.md §2). Recorded under :func:`encoder`."""
    return f"{encoder(hand_id, finger)}/between"


def board(hand_id: str, finger: int) -> str:
    """An emulated board's own report to physics (``qddhand board-emulator``): its
    reading with the torque it applies, while its bridge serves ``encoder`` from the serial
    line (``qddhand run --serial-boards``)."""
    return f"{hand(hand_id)}/finger/{int(finger)}/board"


def board_all(hand_id: str) -> str:
    """Every emulated board's report (physics with ``serial_boards``)."""
    return f"{hand(hand_id)}/finger/*/board"


def encoder_every_tick_all(hand_id: str) -> str:
    """Every encoder reading of every finger, on either key (physics, the recorder)."""
    return f"{encoder_all(hand_id)}/**"


def recorded(key: str) -> str:
    """The channel a key's messages are recorded and replayed on (one per stream)."""
    return key.removesuffix("/between") if key.endswith("/encoder/between") else key


def truth(hand_id: str) -> str:
    return f"{hand(hand_id)}/truth"


def state(hand_id: str) -> str:
    return f"{hand(hand_id)}/coordinator/state"


def event(hand_id: str, service: str) -> str:
    return f"{hand(hand_id)}/event/{_service(service)}"


def event_all(hand_id: str) -> str:
    return f"{hand(hand_id)}/event/*"


def health(hand_id: str, service: str) -> str:
    return f"{hand(hand_id)}/health/{_service(service)}"


def health_all(hand_id: str) -> str:
    return f"{hand(hand_id)}/health/*"


def alive(hand_id: str, service: str) -> str:
    """Liveliness token of one service."""
    return f"{hand(hand_id)}/alive/{_service(service)}"


def alive_all(hand_id: str) -> str:
    return f"{hand(hand_id)}/alive/*"


def verdict(hand_id: str) -> str:
    return f"{hand(hand_id)}/verdict"


def control(hand_id: str) -> str:
    """The coordinator's control queryable (payload ControlRequest, reply ControlReply)."""
    return f"{hand(hand_id)}/control"


def foc_service(finger: int) -> str:
    """The service name of finger ``finger``'s motor board: ``foc0``, ``foc1``, ..."""
    return f"foc{int(finger)}"


def board_service(finger: int) -> str:
    """The service name of finger ``finger``'s emulated board: ``board0``, ..."""
    return f"board{int(finger)}"


def foc_services(n_fingers: int) -> tuple[str, ...]:
    """Every board's service name of an ``n_fingers`` hand, in finger order."""
    return tuple(foc_service(f) for f in range(n_fingers))


def foc_finger(name: str) -> int | None:
    """The finger of a motor board's service name (``foc1`` -> 1); None for another name."""
    match = _FOC.fullmatch(name)
    return int(match.group(1)) if match else None


def episode(hand_id: str) -> str:
    """Episode requests of an episode stack (EpisodeRequest, docs/design.md §3.5)."""
    return f"{hand(hand_id)}/episode"


def episode_hand(hand_id: str, n: int) -> str:
    """The hand id of episode ``n`` of the episode stack ``hand_id``: ``{id}-e{n}``."""
    return check_hand_id(f"{hand_id}-e{n}")


def _service(name: str) -> str:
    if not _SERVICE.fullmatch(name):
        raise ProtoError(f"service name must match [a-z][a-z0-9_]{{0,31}} (got {name!r})")
    return name


# Key suffix patterns (after hand/{id}/) -> message type, for readers of arbitrary keys.
_PATTERNS = (
    (re.compile(r"^rotor$"), m.RotorState),
    (re.compile(r"^finger/[0-7]/(encoder(/between)?|board)$"), m.EncoderReading),
    (re.compile(r"^finger/[0-7]/command$"), m.TorqueCommand),
    (re.compile(r"^truth$"), m.GroundTruth),
    (re.compile(r"^coordinator/state$"), m.CoordinatorState),
    (re.compile(r"^event/[a-z][a-z0-9_]*$"), m.Event),
    (re.compile(r"^health/[a-z][a-z0-9_]*$"), m.Health),
    (re.compile(r"^verdict$"), m.Verdict),
    (re.compile(r"^episode$"), m.EpisodeRequest),
)


def patterns() -> tuple[tuple[str, type], ...]:
    """(regular expression on a key's suffix after ``hand/{id}/``, its message type) of every
    published key of the contract (the control queryable aside)."""
    return tuple((p.pattern, cls) for p, cls in _PATTERNS)


# Keys of earlier contracts that no message is published on any more, and where their
# content went (a recording reader skips their channels with this note).
_RETIRED = (
    (re.compile(r"^finger/[0-7]/applied$"), "encoder v2 carries the applied torque"),
    (re.compile(r"^finger/[0-7]/rotor$"), "rotor v2 is one message per hand, on rotor"),
)


def retired(key: str) -> str:
    """Why ``key`` carries nothing in this contract ('' for a key that was never in it)."""
    try:
        _, suffix = split(key)
    except ProtoError:
        return ""
    return next((why for pattern, why in _RETIRED if pattern.fullmatch(suffix)), "")


def split(key: str) -> tuple[str, str]:
    """``hand/h0/finger/0/encoder`` -> (``h0``, ``finger/0/encoder``)."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT:
        raise ProtoError(f"not a hand key: {key!r}")
    return check_hand_id(parts[1]), parts[2]


def message_type(key: str) -> type:
    """The message type published on ``key``; ProtoError for a key outside the contract."""
    _, suffix = split(key)
    for pattern, cls in _PATTERNS:
        if pattern.fullmatch(suffix):
            return cls
    raise ProtoError(f"no message type is published on {key!r}")


def rehome(key: str, new_hand_id: str) -> str:
    """The same stream under another hand id (replay under a new hand)."""
    _, suffix = split(key)
    return f"{hand(new_hand_id)}/{suffix}"


def is_builtin(key: str) -> bool:
    """Whether ``key`` is a stream of the built-in contract (:func:`message_type` knows it)."""
    try:
        message_type(key)
    except ProtoError:
        return False
    return True


def check_user_suffix(suffix: str) -> str:
    """Validate the suffix (after ``hand/{id}/``) of a user stream: 1 to 8 chunks of
    ``[A-Za-z0-9_-]`` (no wildcard, no ``@``), at most 128 characters, not a stream of the
    built-in contract nor a retired one, not ``control`` nor under ``alive/``, and not ending
    in ``/encoder/between`` (:func:`recorded` files those on another channel)."""
    if (
        not isinstance(suffix, str)
        or len(suffix) > _USER_SUFFIX_MAX
        or not _USER_SUFFIX.fullmatch(suffix)
    ):
        raise ProtoError(
            "a user stream's key suffix must be 1 to 8 '/'-separated chunks of "
            f"[A-Za-z0-9_-], at most {_USER_SUFFIX_MAX} characters (got {suffix!r})"
        )
    if (
        any(p.fullmatch(suffix) for p, _ in _PATTERNS)
        or any(p.fullmatch(suffix) for p, _ in _RETIRED)
        or suffix == "control"
        or suffix.startswith("alive/")
        or suffix.endswith("/encoder/between")
    ):
        raise ProtoError(f"{suffix!r} is a key of the built-in contract, not a user stream's")
    return suffix


def user_stream(hand_id: str, suffix: str) -> str:
    """The key of a user stream (``user_stream("h0", "slip/estimate")`` ->
    ``hand/h0/slip/estimate``); ProtoError for a suffix :func:`check_user_suffix` refuses."""
    return f"{hand(hand_id)}/{check_user_suffix(suffix)}"


def schema(hand_id: str, suffix: str) -> str:
    """The key of the queryable serving the JSON Schema of user stream ``suffix``:
    ``hand/{id}/@schema/{suffix}`` (module docstring)."""
    return f"{hand(hand_id)}/{SCHEMA}/{check_user_suffix(suffix)}"


def schema_all(hand_id: str) -> str:
    """Every user stream's schema queryable of one hand (a query for all of them)."""
    return f"{hand(hand_id)}/{SCHEMA}/**"


def schema_of(key: str) -> str:
    """The schema key of user stream ``key`` (``hand/h0/slip/estimate`` ->
    ``hand/h0/@schema/slip/estimate``); ProtoError for a key that is no user stream's."""
    hand_id, suffix = split(key)
    return schema(hand_id, suffix)
