"""Recordings of a three-finger hand: info, plot, CSV export and resim follow the recorded
hand's finger count (its ``hand_params`` fingers); a recording's messages of another count
are refused; the recorder watches one foc per finger."""

import csv
import time

import pytest
from helpers import board_reading, record_lockstep_tick, run_cli

from qddhand.hand_model.params import load_params
from qddhand.proto import keys
from qddhand.recorder import synthetic
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.plot import PANELS, figure
from qddhand.recorder.reader import open_recording
from qddhand.recorder.resim import resim
from qddhand.recorder.service import watched
from qddhand.recorder.tools import export_csv, info
from qddhand.recorder.writer import SessionWriter
from qddhand.scenarios.loader import load_scenario, scenario_dir
from qddhand.services.coordinator.controller import Coordinator
from qddhand.services.shell.topology import service_graph


@pytest.fixture(scope="module")
def syn3(tmp_path_factory):
    p = tmp_path_factory.mktemp("syn3") / "syn3.mcap"
    synthetic.write_session(p, ticks=60, n_fingers=3)
    return p


def test_the_recorded_hand_gives_the_finger_count(syn3, tmp_path):
    rec = open_recording(syn3)
    assert rec.n_fingers == 3
    rotors = [x for _, _, x in rec.decoded([keys.rotor("h0")])]
    assert len(rotors) == 60 and {len(r.angle_rad) for r in rotors} == {3}
    assert set(rec.channels) >= {keys.encoder("h0", 2), keys.command("h0", 2)}
    assert "hand       3 fingers" in info(syn3).splitlines()
    two = tmp_path / "two.mcap"
    synthetic.write_session(two, ticks=5)
    assert open_recording(two).n_fingers == 2  # no fingers listed: the paper's hand


def test_a_message_of_another_finger_count_than_the_recorded_hand_is_refused(tmp_path):
    p = tmp_path / "mixed.mcap"
    rotor = next(x for k, x in synthetic.messages(ticks=1, n_fingers=3) if k.endswith("rotor"))
    with SessionWriter(p, {"session": {"scenario": "press"}}) as w:  # the paper's hand
        why = w.record(keys.rotor("h0"), rotor.encode(), time.time_ns(), None)
        assert why.startswith("RotorState.angle_rad: ") and why.endswith("(2) (got 3)")
        assert w.stats[keys.rotor("h0")].rejected == 1
        w.write(keys.rotor("h0"), rotor.encode(), 0, 0)  # unchecked: a file made elsewhere
    with pytest.raises(RecordingError, match=r"RotorState\.angle_rad: .*\(2\) \(got 3\)"):
        list(open_recording(p).decoded([keys.rotor("h0")]))


def test_plot_draws_a_line_per_finger(syn3):
    fig, panels = figure(open_recording(syn3))
    assert panels == list(PANELS)
    labels = {line.get_label() for ax in fig.axes for line in ax.get_lines()}
    for f in range(3):
        assert f"finger {f} θ1 (encoders)" in labels
        assert f"finger {f} y (truth)" in labels
        assert f"finger {f} contact force" in labels
        assert f"finger {f} motor 2 " in labels  # torques and currents
    assert not any(label.startswith("finger 3") for label in labels)


def test_csv_export_has_every_fingers_columns(syn3, tmp_path):
    export_csv(syn3, tmp_path)
    with open(tmp_path / "rotor.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 60 and "angle_rad.2.1" in rows[0] and "angle_rad.3.0" not in rows[0]
    with open(tmp_path / "coordinator_state.csv") as f:
        state = next(csv.DictReader(f))
    assert (state["space.2"], state["k.2.1"]) == ("cartesian", "6.0")
    assert (tmp_path / "finger_2_encoder.csv").exists()
    assert run_cli(["info", syn3]) == 0


def _three_finger_press(path, finger=2):
    """A press by ``finger`` of the packaged three-finger hand, its commands from the
    coordinator itself, its encoder readings made up."""
    params = load_params("three_finger")
    overrides = {"task.finger": str(finger)}
    sc = load_scenario("press", overrides)
    coordinator = Coordinator(params, sc.task, sc.dt_s)
    session = {"scenario": "press", "clock": "lockstep", "hand_id": "h0", "overrides": overrides}
    metadata = {"session": session, "hand_params": params.to_dict()}
    text = (scenario_dir() / "press.toml").read_bytes()
    with SessionWriter(path, metadata, [("press.toml", text)]) as w:
        for k in range(100):
            t = round(k * sc.dt_s * 1e9)
            counts = (4000 - k, 4000 + 2 * k)
            encs = [board_reading(f, t, tick=k, counts=counts) for f in range(3)]
            record_lockstep_tick(w, k, encs, coordinator, sc.impedance_every)
        w.finish({})
    return path


def test_resim_of_a_three_finger_session(tmp_path):
    p = _three_finger_press(tmp_path / "p3.mcap")
    res = resim(p)
    assert res.ticks == 20 and not res.missing_encoders and not res.diverged
    assert set(res.max_error_nm) == {(f, j) for f in range(3) for j in range(2)}
    soft = resim(p, ["task.k_n_m=[150,150]"])  # the pressing finger's gains only
    assert soft.diverged and soft.first.finger == 2
    assert all(soft.max_error_nm[(f, j)] == 0.0 for f in (0, 1) for j in (0, 1))
    assert "finger 2 motor 1" in soft.summary()


def test_the_recorder_watches_one_foc_per_finger():
    assert watched(service_graph("", (), 2)) == {"physics", "foc0", "foc1", "coordinator"}
    assert watched(service_graph("", (), 3)) == {"physics", "foc0", "foc1", "foc2", "coordinator"}
