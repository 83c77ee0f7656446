"""Several hands on one router (`qddhand run --hands`): each hand's services hear only their
own hand, and one hand's failure leaves the others' runs as they would have been alone.

Lockstep, so a hand's recording is a function of its scenario and seed: a hand of a two-hand
run records exactly what the same hand records when it runs alone.
"""

from __future__ import annotations

import os
import signal
import uuid

import pytest
from helpers import left_behind, qddhand, run_scenario, service_pid, wait_for

from qddhand import cli
from qddhand.launcher import RunOptions, record_paths, run
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder.format import RECEIVE_STATS
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import canonical_payload

pytestmark = pytest.mark.stack
SETS = ("duration_s=4",)  # long enough to kill a service mid-run


@pytest.fixture
def hands():
    """Two hand ids of their own, and afterwards: no process of either may remain."""
    ids = tuple(f"t{uuid.uuid4().hex[:8]}{x}" for x in "ab")
    yield ids
    assert not (left := left_behind(ids)), f"processes left behind: {left}"


@pytest.fixture(scope="module")
def solo(tmp_path_factory):
    """One hand alone, recorded: its id and recording, the reference of the two-hand runs."""
    hid = f"t{uuid.uuid4().hex[:8]}s"
    d = tmp_path_factory.mktemp("solo")
    return hid, open_recording(run_scenario("press", hid, d, *SETS).record_path)


def _key(key: str, hand_id: str) -> str:
    return key.replace(f"{keys.hand(hand_id)}/", f"{keys.ROOT}/ID/")


def _counts(rec, hand_id: str) -> dict[str, int]:
    """Message counts per channel but health (wall-clock paced), the hand id as ``ID``."""
    return {
        _key(k, hand_id): n
        for k, n in rec.counts.items()
        if rec.channels[k].msg_type is not m.Health
    }


def _content(rec, hand_id: str) -> list:
    """What recorder.tools.digest hashes (every message but health: key, log time and
    canonical payload, sorted), the hand id in the keys as ``ID``: equal for two recordings
    of one hand's run under two ids."""
    wanted = [k for k, ch in rec.channels.items() if ch.msg_type is not m.Health]
    return sorted(
        (_key(k, hand_id), t, canonical_payload(d)) for k, t, _, d in rec.messages(wanted)
    )


def test_each_hand_hears_only_its_own(hands, tmp_path, solo):
    """Two hands, one router: every channel of a hand's recording is under its own hand/ID/,
    with the message counts of a hand running alone (and the recorder's receive counts
    agree); its services and recorder refused nothing; each hand's recording has the solo
    run's content (digest's terms)."""
    solo_id, ref = solo
    a, b = hands
    res = run(
        RunOptions(
            scenario="press",
            hand_id=a,
            hands=hands,
            sets=SETS,
            record_path=str(tmp_path / "{hand}.mcap"),
            log_dir=str(tmp_path / "logs"),
            quiet=True,
        ),
        out=lambda s: None,
    )
    assert res.code == 0, res.failed
    assert [h.hand_id for h in res.hands] == [a, b]
    assert all(h.verdict.passed for h in res.hands), [h.verdict for h in res.hands]
    alone = _content(ref, solo_id)
    for h in res.hands:
        rec = open_recording(h.record_path)
        assert h.record_path == str(tmp_path / f"{h.hand_id}.mcap")
        assert all(k.startswith(f"{keys.hand(h.hand_id)}/") for k in rec.channels), rec.channels
        assert _counts(rec, h.hand_id) == _counts(ref, solo_id)
        stats = rec.metadata[RECEIVE_STATS]
        assert {k: s["count"] for k, s in stats.items() if k in ref.counts} == {
            k: n for k, n in rec.counts.items() if k in ref.counts
        }
        assert all(s["rejected"] == 0 for s in stats.values()), stats
        healths = [k for k, ch in rec.channels.items() if ch.msg_type is m.Health]
        health = {x.service: x for _, _, x in rec.decoded(healths)}  # the last of each
        assert set(health) >= {"physics", "foc0", "foc1", "coordinator", "recorder"}
        assert all(x.rejected == 0 for x in health.values()), health
        assert rec.session["hand_id"] == h.hand_id
        assert _content(rec, h.hand_id) == alone  # as if it ran alone


def test_killing_one_hands_coordinator_leaves_the_other_untouched(hands, tmp_path, solo):
    """SIGKILL hand b's coordinator mid-run: b fails alone (exit 2, its error printed); hand
    a passes with the recording it makes when it runs alone."""
    a, b = hands
    logs = tmp_path / "logs"
    p = qddhand(
        "run",
        "press",
        "--hand-id",
        f"{a},{b}",
        *(x for s in SETS for x in ("--set", s)),
        "--record-path",
        str(tmp_path / "{hand}.mcap"),
        "--log-dir",
        str(logs),
    )
    try:
        log = logs / f"physics-{b}.log"
        wait_for(lambda: log.exists() and "running" in log.read_text(), 60, "hand b to run")
        pid = service_pid(b, "service coordinator")
        assert pid, "no coordinator for hand b"
        os.kill(pid, signal.SIGKILL)
        out, _ = p.communicate(timeout=90)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2, out
    assert f"verdict (hand {a}): PASS" in out, out
    assert f"error: service coordinator-{b} exited with code -9" in out, out
    assert f"recording (hand {a}): {tmp_path / f'{a}.mcap'}" in out
    solo_id, ref = solo
    assert _content(open_recording(tmp_path / f"{a}.mcap"), a) == _content(ref, solo_id)


def test_sigint_stops_every_hand(hands, tmp_path):
    a, b = hands
    logs = tmp_path / "logs"
    p = qddhand(
        "run", "press", "--hands", "2", "--hand-id", f"{a},{b}", "--set", "duration_s=60",
        "--no-record", "--log-dir", str(logs),
    )  # fmt: skip
    try:
        for h in hands:
            log = logs / f"physics-{h}.log"
            wait_for(lambda log=log: log.exists() and "running" in log.read_text(), 60, h)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=20)
    finally:
        p.kill()
        p.wait()
    assert p.returncode == 2 and "interrupted by SIGINT" in out, out


@pytest.mark.parametrize(
    ("args", "error"),
    [
        (["--hands", "0"], "--hands 0: expected at least 1"),
        (["--hand-id", "a,a"], "--hand-id a,a: the ids must differ"),
        (["--hand-id", "a,b/c"], "hand id must match"),
        (["--hands", "2", "--hand-id", "a"], "--hands 2 but --hand-id lists 1 id(s)"),
        (["--hands", "2", "--view"], "--view watches one hand"),
    ],
)
def test_bad_hand_options_are_one_error_line(args, error, capsys):
    assert cli.main(["run", "press", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --") and error in err, err
    assert len(err.strip().splitlines()) == 1


def test_each_hand_gets_its_own_recording_path():
    opts = RunOptions(scenario="press", hands=("h0", "h1"))
    assert record_paths(opts, opts.hands, "T") == {
        "h0": "recordings/T_h0.mcap",
        "h1": "recordings/T_h1.mcap",
    }
    opts.record_path = "/r/{hand}/run.mcap"
    assert record_paths(opts, opts.hands, "T")["h1"] == "/r/h1/run.mcap"
    opts.record_path = "/r/run.mcap"
    assert record_paths(opts, opts.hands, "T")["h1"] == "/r/run_h1.mcap"
    one = RunOptions(scenario="press", hand_id="h5", record_path="/r/x.mcap")
    assert record_paths(one, ("h5",), "T") == {"h5": "/r/x.mcap"}
    assert record_paths(RunOptions(scenario="press", record=False), ("h0",), "T") == {"h0": ""}
