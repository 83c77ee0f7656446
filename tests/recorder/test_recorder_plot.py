"""Report figures: a real press recording (one `qddhand run` of this module) and synthetic ones."""

import time
from pathlib import Path

import pytest
from helpers import run_cli
from matplotlib.image import imread

from qddhand.proto import keys
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.plot import PANELS, plot
from qddhand.recorder.writer import SessionWriter

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def press(press_recording):
    return press_recording


@pytest.fixture(scope="module")
def syn(tmp_path_factory):
    p = tmp_path_factory.mktemp("syn") / "syn.mcap"
    synthetic.write_session(p, ticks=120)
    return p


def test_real_recording_every_panel(press, tmp_path):
    out, panels = plot(press, tmp_path / "press.png")
    assert panels == list(PANELS)
    data = out.read_bytes()
    assert data.startswith(PNG) and len(data) > 20_000
    h, w = imread(out).shape[:2]
    assert w > 1000 and h > 2000  # nine stacked axes


def test_cli_selected_panels(press, tmp_path, capsys):
    out = tmp_path / "two.png"
    assert run_cli(["plot", press, "--what", "force,timing", "-o", out]) == 0
    assert "panels force,timing" in capsys.readouterr().out
    assert out.read_bytes().startswith(PNG) and out.stat().st_size > 20_000


def test_synthetic_defaults_and_formats(syn, tmp_path):
    _, panels = plot(syn, tmp_path / "s.png")
    assert panels == list(PANELS)
    out, _ = plot(syn, tmp_path / "s.svg", what=["joints", "currents"])
    assert b"<svg" in out.read_bytes()[:500]


def test_only_panels_with_data_by_default(tmp_path):
    p = tmp_path / "enc.mcap"
    w = SessionWriter(p, {"session": {"scenario": "x"}})
    for key, msg in synthetic.messages(ticks=30):
        if key.endswith("/encoder") or key.endswith("/command"):
            w.record(key, msg.encode(), time.time_ns(), None)
    w.finish({})
    _, panels = plot(p, tmp_path / "e.png")
    assert panels == ["torques", "currents"]
    with pytest.raises(RecordingError, match=r"no data for panel 'force' \(it needs truth\)"):
        plot(p, tmp_path / "f.png", what="force")
    q = tmp_path / "verdict_only.mcap"
    w = SessionWriter(q, {"session": {"scenario": "x"}})
    v = list(synthetic.messages(ticks=2))[-1][1]
    w.record(keys.verdict("h0"), v.encode(), time.time_ns(), None)
    w.finish({})
    with pytest.raises(RecordingError, match="nothing to plot"):
        plot(q, tmp_path / "v.png")


@pytest.mark.parametrize(
    "out, match",
    [
        ("nodir/p.png", "does not exist"),
        ("", "is a directory"),
        ("p.jpeg", "must end in"),
    ],
)
def test_unwritable_output(syn, tmp_path, out, match):
    with pytest.raises(RecordingError, match=match):
        plot(syn, tmp_path / out if out else tmp_path)


def test_output_under_a_file(syn, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RecordingError, match="does not exist"):
        plot(syn, f / "p.png")


@pytest.mark.parametrize("what", ["", "joints,,nose", ","])
def test_bad_what(syn, tmp_path, what):
    with pytest.raises(RecordingError, match="--what"):
        plot(syn, tmp_path / "p.png", what=what)
