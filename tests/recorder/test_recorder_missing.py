"""recorder.tools.missing: a lockstep file against what its senders counted in health."""

from __future__ import annotations

import time

import msgspec

from qddhand.launcher import recording_gap
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import info, missing
from qddhand.recorder.writer import SessionWriter

H = "h0"
TICKS = 60


def write(path, sent: dict[str, int], drop_rotor: int = 0) -> None:
    """The synthetic session with every health message saying ``sent``, the first
    ``drop_rotor`` rotor states left out."""
    w = SessionWriter(path, {"session": {"scenario": "press", "clock": "lockstep", "hand_id": H}})
    verdict = None
    for key, msg in synthetic.messages(H, TICKS):
        if key == keys.rotor(H) and msg.tick < drop_rotor:
            continue
        out = msgspec.structs.replace(msg, sent=sent) if isinstance(msg, m.Health) else msg
        w.record(key, out.encode(), time.time_ns(), None)
        verdict = out
    w.finish(verdict.to_dict())


# what physics counts in the synthetic session: a rotor state per tick, truth, the verdict
COUNTED = {"rotor": TICKS, "truth": TICKS, "verdict": 1, "recorded": 10**6}


def test_a_complete_file_misses_nothing_and_a_counter_that_is_no_stream_is_ignored(tmp_path):
    write(tmp_path / "a.mcap", COUNTED)
    rec = open_recording(tmp_path / "a.mcap")
    assert missing(rec) == []
    assert "streams    every message its sender counted" in info(rec.path)
    assert recording_gap(str(rec.path)) == ""


def test_a_gap_is_named_with_its_counts_and_fails_a_judged_run(tmp_path):
    write(tmp_path / "g.mcap", COUNTED, drop_rotor=12)
    rec = open_recording(tmp_path / "g.mcap")
    assert missing(rec) == [(keys.rotor(H), TICKS, TICKS - 12)]
    assert f"{keys.rotor(H)}: 48 of 60 recorded" in info(rec.path)
    why = recording_gap(str(rec.path))
    assert "lacks messages its senders counted" in why and "48 of 60" in why


def test_a_stream_never_recorded_is_missing_whole(tmp_path):
    write(tmp_path / "n.mcap", {**COUNTED, "event/coordinator": 3})  # the file has no event
    assert missing(open_recording(tmp_path / "n.mcap")) == [(keys.event(H, "coordinator"), 3, 0)]


def test_the_between_ticks_encoder_key_counts_on_the_encoder_channel(tmp_path):
    """Lockstep boards publish the coordinator's ticks on encoder and the others on
    encoder/between; both are recorded on the encoder channel (keys.recorded)."""
    enc = keys.encoder(H, 0).removeprefix(keys.hand(H) + "/")
    write(tmp_path / "b.mcap", {enc: TICKS - 10, enc + "/between": 10})
    assert missing(open_recording(tmp_path / "b.mcap")) == []
    write(tmp_path / "c.mcap", {enc: TICKS - 10, enc + "/between": 11})
    assert missing(open_recording(tmp_path / "c.mcap")) == [(keys.encoder(H, 0), TICKS + 1, TICKS)]
