import time

import pytest
from mcap.reader import make_reader

from qddhand.proto import keys
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import recover
from qddhand.recorder.writer import SessionWriter

META = {"session": {"scenario": "press"}, "hand_params": {"n1": 2.57}}


def _write_flushed(path, ticks=100, flush_every=10):
    """A finished file flushed every ``flush_every`` ticks; (n written, size) after each flush."""
    marks = []
    w = SessionWriter(path, META, [("a.toml", b"x = 1\n")])
    for n, (key, msg) in enumerate(synthetic.messages(ticks=ticks), 1):
        w.record(key, msg.encode(), time.time_ns(), None)
        if key == keys.truth("h0") and msg.tick % flush_every == flush_every - 1:
            w.flush()
            marks.append((n, path.stat().st_size))
    w.finish(None)
    return marks


def test_recover_complete_file_keeps_everything(tmp_path):
    src = tmp_path / "s.mcap"
    synthetic.write_session(src, ticks=50)
    n, chunks = recover(src, tmp_path / "r.mcap")
    rec = open_recording(tmp_path / "r.mcap")
    assert n == rec.message_count == open_recording(src).message_count
    assert chunks == rec.chunk_count >= 1
    assert rec.metadata["recovered"]["messages"] == n
    assert rec.outcome["passed"] is True  # the outcome record was complete too


@pytest.mark.parametrize("cut", [0.15, 0.4, 0.63, 0.9, 0.999])
def test_truncated_file_keeps_complete_chunks(tmp_path, cut):
    src = tmp_path / "s.mcap"
    marks = _write_flushed(src)
    data = src.read_bytes()
    size = int(len(data) * cut)
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[:size])
    with pytest.raises(RecordingError, match="recover"):
        open_recording(bad)
    n, chunks = recover(bad, tmp_path / "r.mcap")
    total = len(list(synthetic.messages(ticks=100)))
    counts = [0] + [m for m, _ in marks] + [total]  # messages at each chunk end (1 per flush)
    before = sum(1 for _, s in marks if s <= size)  # flushes complete before the cut
    # everything flushed before the cut survives; the chunk written next survives when only
    # its message indexes were cut
    assert (n, chunks) in ((counts[before], before), (counts[before + 1], before + 1))
    rec = open_recording(tmp_path / "r.mcap")
    assert rec.message_count == n
    assert rec.metadata["hand_params"] == {"n1": 2.57}
    assert rec.attachments == {"a.toml": b"x = 1\n"}
    assert rec.outcome is None
    with open(tmp_path / "r.mcap", "rb") as f:  # valid for the mcap library too
        assert sum(1 for _ in make_reader(f).iter_messages()) == n


def test_flushed_then_truncated_loses_nothing_before_the_flush(tmp_path):
    src = tmp_path / "s.mcap"
    marks = _write_flushed(src, ticks=60, flush_every=20)
    data = src.read_bytes()
    for n_at, size_at in marks:
        for extra in (0, 1, 100):
            bad = tmp_path / "cut.mcap"
            bad.write_bytes(data[: size_at + extra])
            n, _ = recover(bad, tmp_path / "r.mcap")
            assert n == n_at


def test_recover_refuses_its_input_and_bad_files(tmp_path):
    src = tmp_path / "s.mcap"
    synthetic.write_session(src, ticks=5)
    with pytest.raises(RecordingError, match="new file"):
        recover(src, src)
    (tmp_path / "t.txt").write_text("hello")
    with pytest.raises(RecordingError, match="not an MCAP"):
        recover(tmp_path / "t.txt", tmp_path / "r.mcap")
