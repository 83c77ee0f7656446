"""The closed loop over real Zenoh between real processes (docs/design.md §1-3)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from helpers import fifo_permitted, run_scenario

from qddhand.proto import keys
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import digest
from qddhand.scenarios.loader import load_scenario

pytestmark = pytest.mark.stack


def truth(path, hand_id):
    return [m for _, _, m in open_recording(path).decoded([keys.truth(hand_id)])]


def test_press_gives_commanded_contact_force(hand_id, tmp_path):
    """k_Y = 100 N/m pressing 1 cm past a rigid surface: steady contact force 1.0 N +-5%."""
    res = run_scenario("press", hand_id, tmp_path)
    assert res.code == 0, res.verdict
    force = res.verdict.metrics["force_mean_n"]
    assert force == pytest.approx(1.0, rel=0.05)
    # ground truth agrees: the last 0.5 s of scale readings are steady
    last = [t.scale_force_n for t in truth(res.record_path, hand_id)[-500:]]
    assert max(last) - min(last) < 0.01
    assert sum(last) / len(last) == pytest.approx(force, rel=1e-6)


def test_hold_against_gravity_and_step_settles(hand_id, tmp_path):
    """Both fingers hold their pose against gravity; a 10 mm step of x_d settles within 1 mm."""
    res = run_scenario("hold", hand_id, tmp_path)
    assert res.code == 0, res.verdict.reason
    samples = truth(res.record_path, hand_id)
    held = [(-0.0104, -0.0989), (0.0104, -0.0989)]
    for t in samples[500:1000]:  # after the 0.2 s ramp, before the step at 1.0 s
        for f in range(2):
            assert math.dist(t.fingertip_m[f], held[f]) < 1e-3
    stepped = (-0.0204, -0.0989)
    for t in samples[2000:]:  # 1 s after the step
        assert math.dist(t.fingertip_m[0], stepped) < 1e-3
        assert math.dist(t.fingertip_m[1], held[1]) < 1e-3


def test_same_scenario_twice_gives_identical_streams(hand_id, tmp_path):
    a = run_scenario("press", hand_id, tmp_path, "duration_s=1.0", tag="a")
    b = run_scenario("press", hand_id, tmp_path, "duration_s=1.0", tag="b")
    streams = [keys.encoder(hand_id, f) for f in range(2)] + [
        keys.command(hand_id, f) for f in range(2)
    ]
    ra, rb = open_recording(a.record_path), open_recording(b.record_path)
    # per stream, in tick order (streams with equal log times interleave arbitrarily)
    pa = sorted((k, t, p) for k, t, _, p in ra.messages(streams))
    pb = sorted((k, t, p) for k, t, _, p in rb.messages(streams))
    assert len(pa) == 2 * 1000 + 2 * 200
    assert pa == pb
    assert digest(a.record_path) == digest(b.record_path)


@pytest.mark.serial  # FIFO loops take both cores while they run: nothing beside them
@pytest.mark.skipif(not fifo_permitted(), reason="needs CAP_SYS_NICE for SCHED_FIFO")
def test_lockstep_under_sched_fifo_gives_the_same_recording(hand_id, tmp_path, monkeypatch):
    """QDD_RT_PRIORITY in lockstep: the loops run SCHED_FIFO (their logs say so), the
    recorder catches up at normal priority, and the recording is the normal run's."""
    a = run_scenario("press", hand_id, tmp_path, "duration_s=1.0", tag="normal")
    monkeypatch.setenv("QDD_RT_PRIORITY", "50")
    b = run_scenario("press", hand_id, tmp_path, "duration_s=1.0", tag="fifo")
    assert (a.code, a.verdict) == (b.code, b.verdict)  # (1 s is short of a press: a fail)
    for name in ("physics", "foc0", "foc1", "coordinator"):
        log = (Path(b.log_dir) / f"{name}.log").read_text()
        assert 'msg="SCHED_FIFO priority set" priority=50' in log, name
    assert digest(a.record_path) == digest(b.record_path)


def test_ground_truth_at_a_lower_rate_keeps_the_verdict(hand_id, tmp_path, monkeypatch):
    """QDD_TRUTH_EVERY=10: physics records truth at 100 Hz (on ticks 0, 10, ...) while its
    judge still sees every tick, so the verdict is the full-rate one."""
    monkeypatch.setenv("QDD_TRUTH_EVERY", "10")
    res = run_scenario("press", hand_id, tmp_path)
    assert res.code == 0, res.verdict
    ticks = [t.tick for t in truth(res.record_path, hand_id)]
    assert ticks == list(range(0, load_scenario("press").n_ticks + 1, 10))
    assert res.verdict.metrics["force_mean_n"] == pytest.approx(1.02711, rel=1e-5)
