"""The recording's time base (recorder.timebase) and the selection of keys and a window."""

from __future__ import annotations

import time

import pytest
from helpers import health_msg

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.selection import Selection, split_globs
from qddhand.recorder.timebase import TimeBase
from qddhand.recorder.tools import export_csv, info
from qddhand.recorder.writer import SessionWriter

S = 10**9


def test_lockstep_log_time_is_control_time_up_to_the_end():
    tb = TimeBase.lockstep(2.0)
    assert tb.log_ns(1234) == 1234 and tb.to_dict()["log_time"] == "control_ns"
    assert tb.admit(0, 0) == "" and tb.admit(3 * S, 0) == ""  # the end plus a second of slack
    assert "past the session's end" in tb.admit(3 * S + 1, 0)


def test_realtime_log_time_is_wall_time_and_stamps_stay_in_the_session():
    tb = TimeBase.realtime(monotonic_ns=500 * S, wall_ns=1_800_000_000 * S)
    assert tb.log_ns(500 * S) == 1_800_000_000 * S  # the start maps to the start's wall time
    assert tb.log_ns(502 * S) - tb.log_ns(500 * S) == 2 * S  # one clock: spans are kept
    d = tb.to_dict()
    assert d["log_time"] == "wall_epoch_ns" and d["origin_log_ns"] == 1_800_000_000 * S
    now = 510 * S
    assert tb.admit(now, now) == "" and tb.admit(now + S // 200, now) == ""
    assert "in the future" in tb.admit(now + 3600 * S, now)
    assert "before the session" in tb.admit(0, now)
    assert tb.admit(500 * S - S // 2, now) == ""  # a sender's queue at start-up


def test_writer_refuses_stamps_outside_the_time_base(tmp_path):
    p = tmp_path / "rt.mcap"
    tb = TimeBase.realtime()
    meta = {"session": {"scenario": "press", "clock": "realtime", "hand_id": "h0"}}
    with SessionWriter(p, meta, time_base=tb) as w:
        key = keys.event("h0", "coordinator")
        now = time.monotonic_ns()
        for t_ns, detail in ((now, "real"), (now + 3600 * S, "future"), (1, "boot")):
            why = w.record(key, m.Event(1, t_ns, "coordinator", "phase", -1, detail).encode(), 0, 0)
            assert (why == "") == (detail == "real"), (detail, why)
    rec = open_recording(p)
    ((_, log_ns, e),) = list(rec.decoded([key]))
    assert e.detail == "real" and log_ns == tb.log_ns(now)
    assert rec.origin_ns == tb.log_ns(tb.origin_ns) and 0 <= rec.session_s(log_ns) < 1
    assert rec.metadata["receive_stats"][key]["rejected"] == 2
    assert "since 20" in info(p)  # a realtime file says when it started, in UTC


def test_info_of_a_realtime_file_says_how_each_loop_kept_its_deadlines(tmp_path):
    p = tmp_path / "rt.mcap"
    meta = {"session": {"scenario": "press", "clock": "realtime", "hand_id": "h0"}}
    with SessionWriter(p, meta, time_base=TimeBase.realtime()) as w:
        now = time.monotonic_ns()
        for service, sent, misses in (
            ("physics", {"rotor": 2000, "truth": 2000}, 20),
            ("foc0", {"finger/0/encoder": 2000}, 0),
            ("recorder", {"recorded": 9000}, 0),
        ):
            h = health_msg(t_ns=now, service=service, sent=sent, deadline_misses=misses)
            assert w.record(keys.health("h0", service), h.encode(), 0, 0) == ""
    lines = info(p).splitlines()
    at = lines.index("deadlines")
    assert [ln.split()[:2] for ln in lines[at + 1 :]] == [["physics", "1.00"], ["foc0", "0.00"]]


def test_selection_globs_and_window(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=40)
    rec = open_recording(p)
    assert split_globs(["a,b", " c "]) == ("a", "b", "c") and split_globs(None) == ()
    with pytest.raises(RecordingError, match="at least one glob"):
        split_globs(" , ")
    sel = Selection(keys=("hand/*/finger/*",), exclude=("*/command",))
    assert sel.topics(rec) == ["hand/h0/finger/0/encoder", "hand/h0/finger/1/encoder"]
    assert sel.window_ns(rec) == (None, None)
    w = Selection(start_s=0.010, end_s=0.020).window_ns(rec)
    ticks = [t.tick for _, _, t in rec.decoded([keys.truth("h0")], start_ns=w[0], end_ns=w[1])]
    assert ticks == list(range(10, 20))
    with pytest.raises(RecordingError, match="leaves no channel"):
        Selection(exclude=("*",)).topics(rec)
    with pytest.raises(RecordingError, match=r"holds no message .* 0\.000 \.\. 0\.040 s"):
        Selection(start_s=5.0).window_ns(rec)
    with pytest.raises(RecordingError, match="must be after"):
        Selection(start_s=2.0, end_s=1.0)


def test_csv_export_of_a_selection_has_session_time(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=40)
    sel = Selection(keys=("*/truth",), start_s=0.005, end_s=0.008)
    (f,) = export_csv(p, tmp_path / "csv", sel)
    rows = f.read_text().splitlines()
    assert f.name == "truth.csv" and len(rows) == 1 + 3
    assert rows[0].endswith(",session_s") and rows[1].endswith(",0.005000000")
