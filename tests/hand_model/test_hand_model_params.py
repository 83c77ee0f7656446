import json
import math
from pathlib import Path

import pytest

from qddhand.hand_model.errors import ParamError
from qddhand.hand_model.params import (
    DEFAULT_PARAMS,
    MAX_FINGERS,
    FingerParams,
    HandParams,
    MotorParams,
    finger_index,
    load_params,
    packaged_hands,
    params_from_table,
)


def test_defaults() -> None:
    p = load_params()
    assert p == DEFAULT_PARAMS == HandParams()
    assert p.n1 == 2.57 and p.encoder_cpr == 16384
    assert p.fingers[0].link1_m + p.fingers[0].link2_m == pytest.approx(0.10531)
    assert [f.side for f in p.fingers] == [1, -1]
    assert p.fingers[1].base_xy_m == (0.04, 0.0)
    m = p.motor
    assert m.kt_nm_per_a == pytest.approx(8.27 / 360, rel=1e-3)
    assert m.flux_linkage_wb == pytest.approx(m.kt_nm_per_a / (1.5 * 7))
    assert m.torque_limit_nm == pytest.approx(m.kt_nm_per_a * m.current_limit_a)
    assert m.max_voltage_v == pytest.approx(12 / math.sqrt(3))
    json.loads(json.dumps(p.to_dict()))
    assert p.to_dict()["fingers"][1]["base_xy_m"] == [0.04, 0.0]


def test_toml_file_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "hand.toml"
    path.write_text(
        """
n1 = 3
[motor]
phase_resistance_ohm = 0.3
[[fingers]]
link1_m = 0.06
link2_m = 0.045
base_xy_m = [-0.05, 0.0]
side = 1
joint_lower_rad = [-0.5, -0.1]
joint_upper_rad = [1.5, 2.0]
[[fingers]]
link1_m = 0.06
"""
    )
    p = load_params(path, {"motor.current_limit_a": 5, "fingers.1.link2_m": 0.05})
    assert p.n1 == 3.0 and isinstance(p.n1, float)
    assert p.motor.phase_resistance_ohm == 0.3
    assert p.motor.current_limit_a == 5.0
    assert p.fingers[0] == FingerParams(0.06, 0.045, (-0.05, 0.0), 1, (-0.5, -0.1), (1.5, 2.0))
    assert p.fingers[1].link1_m == 0.06 and p.fingers[1].link2_m == 0.05
    assert p.fingers[1].side == -1
    assert load_params(overrides={"fingers.0.base_xy_m": (0.0, 0.01)}).fingers[0].base_xy_m == (
        0.0,
        0.01,
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"motor.phase_resistance_ohm": -1.0},
            r"motor\.phase_resistance_ohm must be > 0 \(got -1\.0\)",
        ),
        ({"n1": 0.0}, r"n1 must be > 0 \(got 0\.0\)"),
        ({"n2": -1.0}, "n2 must be > 0"),
        ({"fingers.1.link2_m": 0.0}, r"fingers\[1\]\.link2_m must be > 0"),
        ({"motor.kvv": 1.0}, "unknown parameter 'motor.kvv'"),
        ({"fingers.2.link1_m": 0.05}, "unknown parameter 'fingers.2.link1_m'"),
        ({"motor": 1.0}, "'motor' is a group"),
        ({"encoder_cpr": 3}, "encoder_cpr must be >= 4"),
        ({"encoder_cpr": 4096.0}, "encoder_cpr must be an integer"),
        ({"motor.pole_pairs": 0}, r"motor\.pole_pairs must be >= 1"),
        ({"motor.bus_voltage_v": 0.0}, r"motor\.bus_voltage_v must be > 0"),
        ({"motor.current_limit_a": -2.0}, r"motor\.current_limit_a must be > 0"),
        ({"motor.kv_rpm_per_v": "360"}, r"motor\.kv_rpm_per_v must be a number"),
        ({"motor.kv_rpm_per_v": True}, r"motor\.kv_rpm_per_v must be a number"),
        ({"motor.phase_inductance_h": math.inf}, r"motor\.phase_inductance_h must be finite"),
        ({"motor.quiescent_current_a": -0.1}, r"motor\.quiescent_current_a must be >= 0"),
        ({"fingers.0.side": 0}, r"fingers\[0\]\.side must be \+1 or -1"),
        ({"fingers.0.yaw_rad": 7.0}, r"fingers\[0\]\.yaw_rad must be <= 6\.28"),
        ({"fingers.1.yaw_rad": "1"}, r"fingers\[1\]\.yaw_rad must be a number"),
        (
            {"fingers.0.joint_lower_rad": (2.0, 0.0)},
            r"fingers\[0\]\.joint_lower_rad\[0\] must be <",
        ),
        ({"fingers.1.base_xy_m": (0.0,)}, r"fingers\[1\]\.base_xy_m must be an array of 2 numbers"),
        ({"base_size_m": (0.1, 0.1, 0.1)}, "base_size_m must be an array of 2 numbers"),
        ({"press_reference_joint_rad": "ab"}, "press_reference_joint_rad must be an array"),
    ],
)
def test_invalid_overrides(overrides: dict, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        load_params(overrides=overrides)


def test_invalid_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[motor]\nkvv = 1\n")
    with pytest.raises(ParamError, match=r"unknown parameter 'motor\.kvv'"):
        load_params(path)
    path.write_text("[[fingers]]\nlink1_m = 0.05\n" * (MAX_FINGERS + 1))
    with pytest.raises(ParamError, match="fingers must be an array of 1 to 4 tables"):
        load_params(path)
    path.write_text("fingers = []\n")
    with pytest.raises(ParamError, match="fingers must be an array of 1 to 4 tables"):
        load_params(path)
    path.write_text("motor = 3\n")
    with pytest.raises(ParamError, match="motor must be a table"):
        load_params(path)
    path.write_text("n1 = \n")
    with pytest.raises(ParamError, match="invalid TOML"):
        load_params(path)


def test_direct_construction_validates() -> None:
    with pytest.raises(ParamError, match="phase_resistance_ohm must be > 0"):
        MotorParams(phase_resistance_ohm=0.0)
    for fingers in ((), (FingerParams(),) * (MAX_FINGERS + 1)):
        with pytest.raises(ParamError, match="fingers must be a sequence of 1 to 4"):
            HandParams(fingers=fingers)


def test_finger_count_one_to_four(tmp_path: Path) -> None:
    assert DEFAULT_PARAMS.n_fingers == 2 and MAX_FINGERS == 4
    assert all(f.yaw_rad == 0.0 for f in DEFAULT_PARAMS.fingers)
    for n in range(1, MAX_FINGERS + 1):
        path = tmp_path / f"hand{n}.toml"
        path.write_text("[[fingers]]\nlink1_m = 0.05\n" * n)
        p = load_params(path, {f"fingers.{n - 1}.link2_m": 0.04})
        assert p.n_fingers == n and [f.link1_m for f in p.fingers] == [0.05] * n
        assert p.fingers[-1].link2_m == 0.04
        # finger i starts from the default hand's finger i, extra ones from finger 0's
        assert [f.side for f in p.fingers] == [1, -1, 1, 1][:n]
        assert load_params(overrides=None) == DEFAULT_PARAMS
        assert params_from_table(p.to_dict()) == p  # a recording's hand_params record


def test_finger_index_takes_the_count() -> None:
    assert finger_index(2, "task.finger", 3) == 2 and finger_index(1.0, "f", 2) == 1
    with pytest.raises(ValueError, match=r"task\.finger must be <= 1"):
        finger_index(2, "task.finger", 2)
    with pytest.raises(ValueError, match="must be >= 0"):
        finger_index(-1, "f", 4)


def test_packaged_three_finger_hand() -> None:
    assert "three_finger" in packaged_hands()
    p = load_params("three_finger")
    assert p.n_fingers == 3
    assert [math.degrees(f.yaw_rad) for f in p.fingers] == pytest.approx([0.0, 120.0, 240.0])
    finger0 = DEFAULT_PARAMS.fingers[0]
    for f in p.fingers:  # the paper's finger, turned: base 40 mm from the centre, closing in
        assert f.base_xy_m == (-0.04, 0.0) and f.side == 1
        assert (f.link1_m, f.link2_m, f.joint_lower_rad) == (
            finger0.link1_m,
            finger0.link2_m,
            finger0.joint_lower_rad,
        )
    assert (p.motor, p.n1, p.n2) == (DEFAULT_PARAMS.motor, DEFAULT_PARAMS.n1, DEFAULT_PARAMS.n2)
    with pytest.raises(
        ParamError, match=r"unknown hand 'five_finger' \(packaged: four_finger, three_finger"
    ):
        load_params("five_finger")
