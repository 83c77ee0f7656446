"""A recorder stopped for 10 s (SIGSTOP): realtime loops go on and what is lost is counted
exactly; lockstep waits or fails saying so, never a silent gap (issue 30, items 3 and 5)."""

from __future__ import annotations

import collections
import os
import re
import signal
import time

import pytest
from helpers import run_and_act, service_pid, wait_for

from qddhand.proto import keys
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import lost, missing

pytestmark = pytest.mark.stack
STALL_S = 10.0


def run_with_stalled_recorder(hand_id, port, d, *args: str) -> tuple[int, str]:
    """``qddhand run press ARGS`` with its recorder stopped for STALL_S from 1 s after the
    stack is up: (exit code, stdout)."""

    def act(lines: list[str]) -> None:
        wait_for(lambda: any(ln.startswith("stack up") for ln in lines), 60, "the stack up")
        time.sleep(1.0)
        pid = service_pid(hand_id, "service recorder")
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(STALL_S)
        finally:
            os.kill(pid, signal.SIGCONT)

    return run_and_act(hand_id, port, d, act, *args)


@pytest.mark.serial  # realtime timing: nothing beside it (the lockstep one may share)
def test_a_stalled_recorder_holds_back_no_realtime_loop_and_its_loss_is_counted(
    hand_id, port, tmp_path
):
    path = tmp_path / "stall.mcap"
    args = ("--clock", "realtime", "--set", "duration_s=16", "--record-path", str(path))
    code, out = run_with_stalled_recorder(hand_id, port, tmp_path, *args)
    assert code == 0 and "verdict: PASS" in out, out  # the hand is judged, the loss reported
    # the operator's deadline report (its health does not pass through the recorder): a
    # loop whose publishing waited for the recorder stalled for seconds (a blocking put
    # held physics 3.2 s before realtime publishers dropped on a congested link)
    worst = dict(re.findall(r"^  (\w+) .* worst period ([\d.]+) ms$", out, re.M))
    assert set(worst) == {"physics", "foc0", "foc1", "coordinator"}, out
    assert all(float(ms) < 250 for ms in worst.values()), worst
    rec = open_recording(path)
    reported: collections.Counter[str] = collections.Counter()
    for detail in lost(rec):
        stream, n = re.match(r"(\S+): (\d+) messages lost between", detail).groups()
        reported[keys.recorded(f"{keys.hand(hand_id)}/{stream}")] += int(n)
    short = {ch: sent - got for ch, sent, got in missing(rec)}
    assert short, "a 10 s stall outlasts the links' buffers: messages are lost"
    assert dict(reported) == short  # every stream's loss, exactly
    assert out.count("lost from the recording:") == len(lost(rec)), out
    assert rec.outcome and rec.outcome.get("passed") is True  # the session's end is kept


def test_a_stalled_recorder_in_lockstep_waits_or_fails_saying_what_it_lacks(
    hand_id, port, tmp_path
):
    """Lockstep publishers wait for a stalled recorder: either the links hold and the run
    ends with every message recorded, or Zenoh closes the recorder's link (a put blocked
    for 5 s, docs/design.md §9) and the run exits 2 saying what the recording lacks. Never
    a pass with a gap."""
    path = tmp_path / "stall.mcap"
    code, out = run_with_stalled_recorder(
        hand_id, port, tmp_path, "--set", "duration_s=6", "--record-path", str(path)
    )
    if code == 0:
        rec = open_recording(path)
        assert missing(rec) == [] and lost(rec) == [] and rec.outcome, out
    else:
        assert code == 2, out
        lacks = r"error: \S+ lacks (messages its senders counted|the session's end)"
        assert re.search(lacks, out), out
