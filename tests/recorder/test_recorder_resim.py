"""Re-simulation: a real press recording (one `qddhand run` of this module), and hand-made
recordings whose commands come from the coordinator itself (no physics)."""

from pathlib import Path

import pytest
from helpers import record_lockstep_tick, run_cli

from qddhand.hand_model.params import load_params
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.resim import resim
from qddhand.recorder.writer import SessionWriter
from qddhand.scenarios.loader import load_scenario, scenario_dir
from qddhand.services.coordinator.controller import Coordinator

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def press(press_recording):
    return press_recording


def test_real_recording_resims_exactly(press, capsys):
    res = resim(press)
    assert res.scenario == "press" and res.scenario_source == "attachment press.toml"
    assert res.ticks == 500 and not res.missing_encoders and not res.missing_commands
    assert res.first is None and not res.diverged and res.exit_code == 0
    assert set(res.max_error_nm) == {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert all(e == 0.0 for e in res.max_error_nm.values())
    assert run_cli(["resim", press]) == 0
    assert "identical: no divergence" in capsys.readouterr().out


def test_gain_change_diverges_at_first_tick_where_target_moves(press, capsys):
    res = resim(press, ["task.k_n_m=[150,150]"])
    assert res.diverged and res.exit_code == 1
    assert res.extra == {"task.k_n_m": "[150,150]"}
    # Stiffness multiplies (x_d - x): no effect while x_d == x, i.e. until the press ramp
    # moves the target away from the start. The first impedance tick where it has moved:
    rec = open_recording(press)
    moved = [
        s.tick
        for _, _, s in rec.decoded([keys.state("h0")])
        if any(abs(a - b) > 0 for a, b in zip(s.x_d_m[0], s.x_m[0], strict=True))
    ]
    assert res.first.tick == moved[0] == 5  # found: tick 5, the first tick after the start
    assert res.first.finger == 0 and res.first.error_nm > 0
    # finger 1 is not the pressing finger: untouched by the press gains
    assert res.max_error_nm[(1, 0)] == 0.0 and res.max_error_nm[(1, 1)] == 0.0
    assert res.over[(0, 0)] == res.ticks - 1  # every tick but tick 0 differs
    assert run_cli(["resim", press, "--set", "task.k_n_m=[150,150]"]) == 1
    assert "DIVERGED at tick 5" in capsys.readouterr().out


def test_tolerance(press):
    res = resim(press, ["task.k_n_m=[150,150]"])
    worst = max(res.max_error_nm.values())
    ok = resim(press, ["task.k_n_m=[150,150]"], tolerance_nm=worst)
    assert not ok.diverged and ok.exit_code == 0 and ok.max_error_nm == res.max_error_nm
    assert "within tolerance" in ok.summary()
    tight = resim(press, ["task.k_n_m=[150,150]"], tolerance_nm=worst / 2)
    assert tight.diverged and tight.first.tick > res.first.tick


# -- hand-made recordings: commands from the coordinator, encoders made up -----------------
def _made_up(path, sets, attach=True, hand_params=True, drop_tick=None):
    """A press session whose commands are what the coordinator computes with ``sets``."""
    sc = load_scenario("press", sets)
    coordinator = Coordinator(load_params(None), sc.task, sc.dt_s)
    metadata = {
        "session": {
            "scenario": "press",
            "seed": 0,
            "clock": "lockstep",
            "hand_id": "h0",
            "impedance_every": sc.impedance_every,
            "overrides": dict(sets),
        }
    }
    if hand_params:
        metadata["hand_params"] = {"n1": 2.57, "motor": {"current_limit_a": 5.01}}
    text = (scenario_dir() / "press.toml").read_bytes()
    w = SessionWriter(path, metadata, [("press.toml", text)] if attach else [])
    for k in range(0, 200):
        t = round(k * sc.dt_s * 1e9)
        encs = [
            m.EncoderReading(
                k,
                t,
                f,
                counts,
                (0.0, 0.0),
                (0.0,) * 2,
                (0.0,) * 2,
                0.0,
                (25.0, 25.0),
                0,
                (0.0,) * 2,
            )
            for f, counts in enumerate(((5361 - k, 5361 + 2 * k), (0, 4020)))
        ]
        record_lockstep_tick(
            w, k, encs, coordinator, sc.impedance_every, record_encoders=k != drop_tick
        )
    w.finish({})
    return path


def test_session_overrides_are_applied(tmp_path):
    p = _made_up(tmp_path / "o.mcap", {"task.k_n_m": "[150, 150]", "task.ramp_s": "0.05"})
    res = resim(p)
    assert res.overrides == {"task.k_n_m": "[150, 150]", "task.ramp_s": "0.05"}
    assert res.ticks == 40 and not res.diverged
    # a resim-only override on top of the session's: back to the packaged gains -> diverges
    back = resim(p, {"task.k_n_m": "[100, 100]"})
    assert back.diverged and back.first.tick == 5


def test_no_attachment_uses_packaged_scenario(tmp_path):
    p = _made_up(tmp_path / "n.mcap", {}, attach=False, hand_params=False)
    res = resim(p)
    assert not res.diverged and res.scenario_source.endswith("press.toml")
    assert any("no scenario attached" in n for n in res.notes)
    assert any("default (paper) hand" in n for n in res.notes)


def test_missing_encoder_tick_is_skipped_and_reported(tmp_path):
    p = _made_up(tmp_path / "d.mcap", {}, drop_tick=50)
    res = resim(p)
    assert res.missing_encoders == [50] and res.ticks == 39
    assert "skipped    1 ticks" in res.summary()


def test_bad_inputs(tmp_path):
    syn = tmp_path / "syn.mcap"
    synthetic.write_session(syn, ticks=20)  # its attached press.toml is only a name
    with pytest.raises(RecordingError, match=r"scenario of .*duration_s"):
        resim(syn)
    p = _made_up(tmp_path / "ok.mcap", {})
    with pytest.raises(RecordingError, match="unknown scenario key 'nope'"):
        resim(p, ["nope.x=1"])
    with pytest.raises(RecordingError, match="expected KEY=VALUE"):
        resim(p, ["task.k_n_m"])
    with pytest.raises(RecordingError, match="tolerance"):
        resim(p, tolerance_nm=-1.0)
    w = SessionWriter(tmp_path / "noenc.mcap", {"session": {"scenario": "press"}})
    w.record(
        keys.truth("h0"),
        next(v for k, v in synthetic.messages() if k.endswith("truth")).encode(),
        0,
        None,
    )
    w.finish({})
    with pytest.raises(RecordingError, match="no encoder channel"):
        resim(tmp_path / "noenc.mcap")
