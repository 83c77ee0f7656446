"""Key expressions: every key under hand/{id}/, strict ids, key -> message type."""

from __future__ import annotations

import pytest

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError

HAND = "h0"


def _builders(hand_id: str) -> dict[str, str]:
    return {
        "hand": keys.hand(hand_id),
        "everything": keys.everything(hand_id),
        "rotor": keys.rotor(hand_id),
        "encoder_between": keys.encoder_between(hand_id, 1),
        "encoder_every_tick_all": keys.encoder_every_tick_all(hand_id),
        "encoder": keys.encoder(hand_id, 1),
        "command": keys.command(hand_id, 0),
        "encoder_all": keys.encoder_all(hand_id),
        "truth": keys.truth(hand_id),
        "state": keys.state(hand_id),
        "event": keys.event(hand_id, "physics"),
        "health": keys.health(hand_id, "foc0"),
        "health_all": keys.health_all(hand_id),
        "alive": keys.alive(hand_id, "coordinator"),
        "alive_all": keys.alive_all(hand_id),
        "verdict": keys.verdict(hand_id),
        "control": keys.control(hand_id),
    }


@pytest.mark.parametrize("hand_id", ["h0", "H-1", "a_b", "x" * 32, "0"])
def test_every_builder_is_under_hand_id(hand_id: str) -> None:
    for name, key in _builders(hand_id).items():
        if name == "hand":
            assert key == f"hand/{hand_id}"
        else:
            assert key.startswith(f"hand/{hand_id}/"), (name, key)
        assert "//" not in key
        assert not key.endswith("/")


def test_exact_keys() -> None:
    b = _builders(HAND)
    assert b["everything"] == "hand/h0/**"
    assert b["rotor"] == "hand/h0/rotor"
    assert b["encoder_between"] == "hand/h0/finger/1/encoder/between"
    assert b["encoder_every_tick_all"] == "hand/h0/finger/*/encoder/**"
    assert b["encoder"] == "hand/h0/finger/1/encoder"
    assert b["command"] == "hand/h0/finger/0/command"
    assert b["encoder_all"] == "hand/h0/finger/*/encoder"
    assert b["truth"] == "hand/h0/truth"
    assert b["state"] == "hand/h0/coordinator/state"
    assert b["event"] == "hand/h0/event/physics"
    assert b["health"] == "hand/h0/health/foc0"
    assert b["health_all"] == "hand/h0/health/*"
    assert b["alive"] == "hand/h0/alive/coordinator"
    assert b["alive_all"] == "hand/h0/alive/*"
    assert b["verdict"] == "hand/h0/verdict"
    assert b["control"] == "hand/h0/control"


def test_hands_do_not_share_keys() -> None:
    a, b = _builders("h0"), _builders("h1")
    assert not set(a.values()) & set(b.values())


@pytest.mark.parametrize(
    "bad",
    ["", "a/b", "*", "**", "x" * 33, "a b", "h0$", "é", "a.b", "h?", None, 5, b"h0"],
    ids=repr,
)
def test_check_hand_id_refuses(bad: object) -> None:
    with pytest.raises(ProtoError) as ei:
        keys.check_hand_id(bad)  # type: ignore[arg-type]
    assert type(ei.value) is ProtoError
    assert "hand id" in str(ei.value)
    with pytest.raises(ProtoError):
        keys.truth(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", ["h0\n", "physics\n"], ids=["hand-id", "service"])
def test_trailing_newline_is_refused(bad: str) -> None:
    with pytest.raises(ProtoError):
        if bad.startswith("h"):
            keys.check_hand_id(bad)
        else:
            keys.health(HAND, bad)


def test_check_hand_id_accepts_and_returns() -> None:
    for ok in ("h0", "A", "x" * 32, "left-hand_2"):
        assert keys.check_hand_id(ok) == ok


@pytest.mark.parametrize("bad", ["", "Physics", "0foc", "foc-0", "a/b", "*", "x" * 33])
def test_service_names_are_checked(bad: str) -> None:
    for builder in (keys.event, keys.health, keys.alive):
        with pytest.raises(ProtoError, match="service name"):
            builder(HAND, bad)


def test_foc_service_names() -> None:
    assert [keys.foc_service(f) for f in (0, 1, 7)] == ["foc0", "foc1", "foc7"]
    assert keys.foc_services(2) == ("foc0", "foc1")
    assert [keys.foc_finger(keys.foc_service(f)) for f in range(8)] == list(range(8))
    for other in ("foc", "foc8", "foc01", "xfoc0", "physics"):
        assert keys.foc_finger(other) is None, other


PUBLISHED = [
    (keys.encoder, m.EncoderReading),
    (keys.encoder_between, m.EncoderReading),
    (keys.command, m.TorqueCommand),
]


@pytest.mark.parametrize("finger", range(8))
def test_message_type_of_finger_keys(finger: int) -> None:
    for builder, cls in PUBLISHED:
        assert keys.message_type(builder(HAND, finger)) is cls


def test_message_type_of_every_published_key() -> None:
    expect = {
        keys.rotor(HAND): m.RotorState,
        keys.truth(HAND): m.GroundTruth,
        keys.state(HAND): m.CoordinatorState,
        keys.event(HAND, "coordinator"): m.Event,
        keys.event("other", "physics"): m.Event,
        keys.health(HAND, "foc1"): m.Health,
        keys.health(HAND, "recorder"): m.Health,
        keys.verdict(HAND): m.Verdict,
        keys.episode(HAND): m.EpisodeRequest,
    }
    for key, cls in expect.items():
        assert keys.message_type(key) is cls, key
    published = {cls for _, cls in PUBLISHED} | set(expect.values())
    # ControlRequest/Reply travel as query payloads on the control key, not as publications
    assert published == set(m.ALL_MESSAGES) - {m.ControlRequest, m.ControlReply}


def test_an_episode_has_its_own_hand_id() -> None:
    assert keys.episode_hand("h0", 12) == "h0-e12"
    with pytest.raises(ProtoError):
        keys.episode_hand("h" * 30, 12345)  # past the 32 characters of a hand id


@pytest.mark.parametrize(
    "key",
    [
        "hand/h0/finger/8/encoder",
        "hand/h0/finger/-1/encoder",
        "hand/h0/finger/0/rotor",  # v1's per-finger rotor key: now one per hand
        "hand/h0/finger/0/encoder/other",
        "hand/h0/finger/0/torque",
        "hand/h0/finger/*/encoder",
        "hand/h0/finger/0/applied",  # v1's own applied-torque key: now in the encoder reading
        "hand/h0/truth/x",
        "hand/h0/control",
        "hand/h0/alive/physics",
        "hand/h0/health/Foc",
        "hand/h0/health/",
        "hand/h0/",
        "hand/h0",
        "hand",
        "",
        "hands/h0/truth",
        "other/h0/truth",
        "hand/bad id/truth",
        "hand//truth",
        "hand/*/truth",
        "hand/h0/**",
    ],
)
def test_message_type_refuses_unknown_keys(key: str) -> None:
    with pytest.raises(ProtoError) as ei:
        keys.message_type(key)
    assert type(ei.value) is ProtoError


def test_split() -> None:
    assert keys.split("hand/h0/finger/0/encoder") == ("h0", "finger/0/encoder")
    assert keys.split("hand/x_1/truth") == ("x_1", "truth")
    assert keys.split("hand/h0/a/b/c/d") == ("h0", "a/b/c/d")
    for bad in ("hand/h0", "hand", "foo/h0/truth", "hand/a b/truth", "hand//truth"):
        with pytest.raises(ProtoError):
            keys.split(bad)


def test_rehome() -> None:
    for key in _builders(HAND).values():
        if key == keys.hand(HAND):
            continue
        moved = keys.rehome(key, "h9")
        assert moved.startswith("hand/h9/")
        assert keys.split(moved)[1] == keys.split(key)[1]
        assert keys.rehome(moved, HAND) == key
    assert keys.rehome("hand/h0/finger/1/encoder", "left") == "hand/left/finger/1/encoder"
    assert keys.message_type(keys.rehome(keys.truth(HAND), "h1")) is m.GroundTruth


def test_recorded_and_retired_keys() -> None:
    assert keys.recorded(keys.encoder_between(HAND, 1)) == keys.encoder(HAND, 1)
    assert keys.recorded(keys.encoder(HAND, 1)) == keys.encoder(HAND, 1)
    assert keys.recorded(keys.truth(HAND)) == keys.truth(HAND)
    assert "applied torque" in keys.retired("hand/h0/finger/1/applied")
    assert "one message per hand" in keys.retired("hand/h0/finger/0/rotor")
    assert keys.retired(keys.rotor(HAND)) == keys.retired("hand/h0/nonsense") == ""


def test_rehome_refuses_bad_input() -> None:
    with pytest.raises(ProtoError):
        keys.rehome("hand/h0/truth", "a/b")
    with pytest.raises(ProtoError):
        keys.rehome("nothand/h0/truth", "h1")
