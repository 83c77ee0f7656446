import csv

from qddhand.proto import keys
from qddhand.recorder import synthetic
from qddhand.recorder.tools import csv_name, export_csv, flatten, info


def test_flatten_names():
    assert flatten({"a": [[1, 2], [3, 4]], "o": [{"n": "x"}], "s": 1}) == {
        "a.0.0": 1,
        "a.0.1": 2,
        "a.1.0": 3,
        "a.1.1": 4,
        "o.0.n": "x",
        "s": 1,
    }


def test_export_one_csv_per_channel(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=10)
    files = export_csv(p, tmp_path / "csv")
    names = {f.name for f in files}
    assert csv_name(keys.truth("h0")) == "truth.csv"
    assert {"rotor.csv", "finger_0_encoder.csv", "truth.csv", "coordinator_state.csv"} <= names
    assert "verdict.csv" in names
    with open(tmp_path / "csv" / "truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 10
    cols = list(rows[0])
    assert cols[:2] == ["tick", "t_ns"]
    assert "fingertip_m.0.1" in cols and "objects.0.position_m.2" in cols
    assert "v" not in cols
    assert rows[3]["tick"] == "3" and float(rows[3]["fingertip_m.0.0"]) == 0.003
    with open(tmp_path / "csv" / "verdict.csv", newline="") as f:
        (v,) = list(csv.DictReader(f))
    assert v["passed"] == "True" and v["metrics.peak_force_n"] == "1.5"


def test_info_summary(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=100)
    text = info(p)
    assert "duration   0.100 s" in text
    assert "scenario=press" in text and "PASSED press: ok" in text
    assert "hand/h0/truth" in text and "1000.0 Hz" in text
