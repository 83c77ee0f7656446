"""A disk that fills mid-session (a real 2 MiB tmpfs, filled by another file once the
recording holds a few chunks): the recording is a valid MCAP up to its last flush (summary
and index written, readable by `qddhand info` and the mcap library), the recorder logs one
error line and reads on, so the control loops run to the end; a lockstep run ends with one
`error:` line naming the file (exit 2), a realtime one is judged on the hand with one
warning."""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from pathlib import Path

import pytest
from helpers import qddhand, wait_for
from mcap.reader import make_reader

from qddhand.recorder import format as fmt
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.salvage import recover
from qddhand.recorder.tools import info
from qddhand.recorder.writer import SessionWriter

META = {"session": {"scenario": "press"}, "hand_params": {}}
#: the recording's size at which the disk fills, bytes: a few chunks flushed by then
FILL_AT = 200 * 1024
STOP_LINE = 'msg="recording stopped: the file is finished at its last flush'


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (root only), unmounted at the end."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    d = tmp_path / "disk"
    d.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], check=True)
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=True)


def fill(d, leave: int = 0) -> None:
    """Take every byte left on ``d`` but ``leave`` (a filler file, written until ENOSPC)."""
    spare = d / "spare"
    spare.write_bytes(b"\0" * leave)
    with open(d / "filler", "wb", buffering=0) as f:
        for piece in (1 << 16, 1 << 12, 1 << 9, 1):
            with contextlib.suppress(OSError):
                while True:
                    f.write(b"\0" * piece)
    spare.unlink()


def run_filling(d, tmp_path, hand_id, *args: str) -> tuple[int, str, Path, int]:
    """``qddhand run press ARGS`` recording onto ``d``, which fills once the recording holds
    a few chunks: (exit code, output, recording, its size then)."""
    rec = d / "run.mcap"
    p = qddhand(
        "run", "press", "--hand-id", hand_id, "--record-path", str(rec),
        "--log-dir", str(tmp_path / "logs"), *args,
    )  # fmt: skip

    def grown() -> int:
        n = rec.stat().st_size if rec.exists() else 0
        return n if n >= FILL_AT else 0

    try:
        size = wait_for(grown, 60, "the recording to grow")
        fill(d)
        out, _ = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    return p.returncode, out, rec, size


def check_stopped_file(rec, size: int, tmp_path) -> None:
    """A valid recording holding what it had when the disk filled, with its `stopped`
    record; one error line in the recorder's log."""
    r = open_recording(rec)
    stop = r.metadata[fmt.STOPPED]
    assert stop["reason"].startswith("disk full"), stop
    assert r.message_count == stop["messages"] > 0 and r.outcome is None
    assert rec.stat().st_size > size // 2  # the chunks flushed before, not just a header
    with open(rec, "rb") as f:  # the mcap library reads it whole, CRCs checked
        assert (
            sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == stop["messages"]
        )
    assert "stopped    the recorder stopped writing at" in info(rec)
    log = (tmp_path / "logs" / "recorder.log").read_text()
    assert log.count(" error ") == 1 and log.count(STOP_LINE) == 1, log


def test_lockstep_run_on_a_full_disk_ends_in_one_error_line(small_disk, tmp_path, hand_id):
    code, out, rec, size = run_filling(small_disk, tmp_path, hand_id)
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1, out
    assert errors[0].startswith(f"error: {rec}: the recorder stopped writing at "), errors
    assert "disk full" in errors[0] and "Traceback" not in out
    assert "verdict: PASS" in out  # the loops ran to the end: the hand was judged
    check_stopped_file(rec, size, tmp_path)


def test_realtime_run_on_a_full_disk_is_judged_on_the_hand(small_disk, tmp_path, hand_id):
    # 6 s: the disk fills mid-session even when a loaded machine's recorder lags (a 2 s
    # press could end, verdict written, before its file reached FILL_AT)
    code, out, rec, size = run_filling(
        small_disk, tmp_path, hand_id, "--clock", "realtime", "--set", "duration_s=6"
    )
    assert code in (0, 1) and "error:" not in out, out  # judged, pass or fail
    assert "verdict: " in out and "exited with code" not in out, out
    warnings = [line for line in out.splitlines() if "the recorder stopped writing" in line]
    assert len(warnings) == 1 and warnings[0].startswith("warning: lost from the recording:")
    check_stopped_file(rec, size, tmp_path)


def test_a_writer_that_cannot_finish_keeps_its_last_flush(small_disk):
    path = small_disk / "s.mcap"
    w = SessionWriter(path, META)
    msgs = list(synthetic.messages(ticks=400))
    for key, msg in msgs[:1000]:
        w.record(key, msg.encode(), time.time_ns(), None)
    w.flush()
    fill(small_disk)
    for key, msg in msgs[1000:]:  # in the chunk in memory: written at finish, or never
        w.record(key, msg.encode(), time.time_ns(), None)
    w.finish({"passed": True})
    assert w.stopped.startswith("disk full")
    r = open_recording(path)
    assert r.message_count == r.metadata[fmt.STOPPED]["messages"] == 1000 and r.outcome is None


def test_a_chunk_the_writer_closed_when_full_is_kept(small_disk):
    """A backlog drained in a burst fills chunks between two flushes: each is kept (CI: a
    realtime run's first chunk, written so before the first flush after the header, was
    lost to the disk filling)."""
    path = small_disk / "s.mcap"
    w = SessionWriter(path, META)
    header = w.out.size
    n = 0
    for key, msg in synthetic.messages(ticks=5000):
        w.record(key, msg.encode(), time.time_ns(), None)
        n += 1
        if w.out.size > header:  # the writer closed a chunk: no flush was asked for
            break
    fill(small_disk)
    for key, msg in synthetic.messages(ticks=50):  # into the next chunk: never written
        w.record(key, msg.encode(), time.time_ns(), None)
    w.finish({"passed": True})
    assert w.stopped.startswith("disk full")
    r = open_recording(path)
    assert r.message_count == r.metadata[fmt.STOPPED]["messages"] == n > 1000


def test_no_recording_starts_on_a_full_disk(small_disk):
    fill(small_disk)
    with pytest.raises(RecordingError, match=r"cannot create recording .*No space left on device"):
        SessionWriter(small_disk / "s.mcap", META)


def test_recover_onto_a_full_disk_says_so(small_disk, tmp_path):
    src = tmp_path / "src.mcap"
    synthetic.write_session(src, ticks=2000)
    fill(small_disk, leave=100 * 1024)  # room for the reserve, not for the copy
    with pytest.raises(RecordingError, match=r"cannot write .*r\.mcap: disk full"):
        recover(src, small_disk / "r.mcap")
