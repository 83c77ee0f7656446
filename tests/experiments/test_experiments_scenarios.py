"""The paper's experiments as scenarios (docs/design.md §5): verdicts over the real stack,
the batch runner, and the rule that the coordinator only ever reads encoder readings."""

from __future__ import annotations

import json

import pytest
from helpers import phase_changes
from helpers import run_scenario as stack_run

from qddhand.batch import run_batch
from qddhand.batch_plan import sample_overrides, wilson_interval
from qddhand.force_plot import plot, stages
from qddhand.hand_model.params import DEFAULT_PARAMS
from qddhand.proto import keys
from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.world_spec import WorldSpec, WorldSpecError
from qddhand.services.physics.world import HandWorld
from qddhand.services.shell.stamps import StampClock


def run_scenario(name, hand_id, tmp_path, *sets):
    return stack_run(name, hand_id, tmp_path, *sets, record=False)


# ------------------------------------------------------------------ multi-process verdicts


@pytest.mark.stack
@pytest.mark.parametrize(
    ("name", "k_n_cm"), [("press_sweep_k050", 0.5), ("press_sweep", 1.0), ("press_sweep_k200", 2.0)]
)
def test_force_vs_displacement_slope_is_the_commanded_stiffness(name, k_n_cm, hand_id, tmp_path):
    res = run_scenario(name, hand_id, tmp_path)
    m = res.verdict.metrics
    assert m["slope_n_cm"] == pytest.approx(k_n_cm, rel=0.05)
    rows = stages(m)
    assert len(rows) >= 8
    for r in rows:  # every stage on the line F = k * displacement
        assert r["force_n"] == pytest.approx(k_n_cm * r["disp_cm"], rel=0.05, abs=0.02)
    # efficiency = force / (quiescent + bus currents) peaks between 1.5 and 3 N
    assert 1.5 <= m["efficiency_peak_fit_force_n"] <= 3.0
    assert 1.5 <= m["efficiency_peak_force_n"] <= 3.0
    assert res.code == 0, res.verdict.reason
    png = plot([(name, m)], tmp_path / "fig.png")
    assert png.stat().st_size > 10_000


@pytest.mark.stack
def test_max_force_at_the_current_limit(hand_id, tmp_path):
    res = run_scenario("press_max", hand_id, tmp_path)
    assert res.verdict.metrics["max_force_n"] == pytest.approx(8.2, rel=0.05)
    assert res.code == 0


@pytest.mark.stack
def test_smack_and_snatch_lifts_the_ball(hand_id, tmp_path):
    res = run_scenario("smack_snatch", hand_id, tmp_path)
    assert res.code == 0, res.verdict.reason
    assert res.verdict.metrics["lift_mm"] > 50
    assert "free -> close" in phase_changes(res)  # closed on the encoder trigger, not on a timer


@pytest.mark.stack
def test_smack_and_snatch_egg_stays_under_its_breaking_force(hand_id, tmp_path):
    res = run_scenario("smack_snatch_egg", hand_id, tmp_path)
    limit_n = load_scenario("smack_snatch_egg").raw["success"]["max_contact_force_n"]
    assert limit_n == 25.0  # the documented threshold, not raised to make it pass
    m = res.verdict.metrics
    assert m["peak_contact_force_window_n"] < limit_n
    assert m["lift_mm"] > 50
    assert res.code == 0, res.verdict.reason


@pytest.mark.stack
def test_batch_of_randomised_trials(tmp_path):
    # the fastest dips, where the table used to pin the fingertips (4/16 passed above 0.73 m/s)
    s = run_batch(
        "smack_snatch",
        3,
        seed=7,
        jobs=2,
        sets=["world.wrist.dip.speed_m_s=0.95"],
        out=tmp_path / "results.jsonl",
        log_root=str(tmp_path),
    )
    assert s["trials"] == 3
    assert len({tuple(r["overrides"]) for r in s["results"]}) == 3
    lo, hi = s["wilson95"]
    assert lo <= s["success_rate"] <= hi
    assert s["successes"] + sum(s["causes"].values()) == 3
    json.dumps(s)
    assert s["successes"] == 3, s["causes"]


# ------------------------------------------------------------------ pure


def test_wilson_interval():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(48, 50)
    assert lo == pytest.approx(0.865, abs=0.002)
    assert hi == pytest.approx(0.989, abs=0.002)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_random_overrides_are_seeded_and_within_range():
    sc = load_scenario("smack_snatch")
    ranges = sc.raw["random"]
    assert sample_overrides(ranges, 3, 5) == sample_overrides(ranges, 3, 5)
    assert sample_overrides(ranges, 3, 5) != sample_overrides(ranges, 3, 6)
    for i in range(20):
        ov = dict(s.split("=", 1) for s in sample_overrides(ranges, 0, i))
        sc = load_scenario("smack_snatch", ov)
        spec = WorldSpec.from_dict(sc.world)
        r = spec.object("ball").radius_m
        assert 0.020 <= r <= 0.035
        assert spec.object("ball").position_m[2] == pytest.approx(spec.object("table").top_z_m + r)
    # the documented ranges: 40-70 mm balls, table +-30 mm, 0.2-1.0 m/s
    assert ranges["world.objects.ball.radius_m"] == [0.020, 0.035]
    assert ranges["world.wrist.dip.speed_m_s"] == [0.2, 1.0]


def test_world_spec_dip_disturbance_and_named_objects():
    d = {
        "objects": {
            "table": {"shape": "box", "size_m": [0.2, 0.2, 0.02], "position_m": [0, 0, 0]},
            "cyl": {
                "shape": "cylinder",
                "radius_m": 0.01,
                "length_m": 0.03,
                "position_m": [0, 0, 0.5],
                "mass_kg": 0.1,
                "on": "table",
            },
        },
        "wrist": {"dip": {"start_z_m": 0.3, "above": "cyl", "clearance_m": 0.01, "speed_m_s": 0.5}},
        "disturbances": [{"object": "cyl", "t_s": 0.0, "duration_s": 0.05, "force_n": [0, 0, 5]}],
    }
    spec = WorldSpec.from_dict(d)
    assert spec.object("cyl").position_m[2] == pytest.approx(0.02)
    bottom = 0.03 + 0.01
    t1 = 0.2 + (0.3 - bottom) / 0.5
    assert spec.wrist.position_at(t1)[2] == pytest.approx(bottom)
    assert spec.wrist.velocity_at(t1 - 0.01)[2] == pytest.approx(-0.5)
    with HandWorld(DEFAULT_PARAMS, spec, 1e-3) as w:
        for k in range(50):  # 5 N up on a 0.1 kg cylinder: it leaves the table
            w.step([(0.0, 0.0), (0.0, 0.0)], k * 1e-3)
        z = w.truth().objects[0].position_m[2]
    assert z > 0.02 + 0.5 * (5 / 0.1 - 9.81) * 0.05**2 * 0.8
    bad = {**d, "disturbances": [{"object": "table", "t_s": 0, "duration_s": 1}]}
    with pytest.raises(WorldSpecError, match="not a dynamic object"):
        WorldSpec.from_dict(bad)


# ------------------------------------------------------------------ the coordinator's inputs


class _Stop(Exception):
    pass


class _FakeInbox:
    def __init__(self, key, bus=None):
        self.key, self.bus = key, bus

    def get(self, timeout_s=None):
        raise _Stop

    def drain(self):
        return []


class _FakeBus:
    """Records every key the coordinator subscribes to or serves; stops at the first read."""

    def __init__(self, cfg):
        self.cfg, self.name = cfg, "coordinator"
        self.stamps = StampClock(cfg.stamp_clock)
        self.inboxes, self.queryables, self.pub_keys, self.publishers = [], [], [], []

    def inbox(self, key, msg_type, sources=(), capacity=1024, decode=None):
        self.inboxes.append((key, msg_type.__name__))
        return _FakeInbox(key, self)

    def queryable(self, key, capacity=64):
        self.queryables.append(key)
        return _FakeInbox(key)

    def publisher(self, key, remote_only=False, block=None):
        self.pub_keys.append(key)
        nothing = lambda self, m: None  # noqa: E731
        return type("P", (), {"put": nothing, "put_raw": nothing, "busy_s": 0.0})()

    def __getattr__(self, name):  # declare_token, watch, ... : no-ops
        return lambda *a, **k: None


class _Log:
    def __getattr__(self, name):
        return lambda *a, **k: None


@pytest.mark.parametrize("scenario", ["press_sweep", "smack_snatch", "press", "hold"])
def test_coordinator_subscribes_to_encoder_readings_only(scenario):
    from qddhand.services.coordinator.service import body
    from qddhand.services.shell.config import resolve

    cfg = resolve("coordinator", env={"QDD_SCENARIO": scenario, "QDD_HAND_ID": "hx"})
    bus = _FakeBus(cfg)
    with pytest.raises(_Stop):
        body(cfg, bus, _Log())
    assert bus.inboxes == [(keys.encoder_all("hx"), "EncoderReading")]
    assert bus.queryables == [keys.control("hx")]  # operator requests, never ground truth
    assert keys.truth("hx") not in bus.pub_keys + [k for k, _ in bus.inboxes]


@pytest.mark.stack
def test_in_hand_rolling_rotates_and_translates_the_ball(hand_id, tmp_path):
    res = run_scenario("inhand_roll", hand_id, tmp_path)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    assert m["rotation_deg"] >= 60
    assert m["translation_mm"] >= 15
    assert m["final_drift_mm"] < 5  # back where it started in the hand, not dropped


@pytest.mark.stack
def test_force_closure_grasp_survives_an_external_wrench(hand_id, tmp_path):
    res = run_scenario("pliers_wrench", hand_id, tmp_path)
    m = res.verdict.metrics
    assert res.code == 0, res.verdict.reason
    assert 0.3 < m["pulse_peak_displacement_mm"] < 10  # it gives way, compliantly
    assert m["settle_spread_mm"] < 1.0


def test_windowed_contact_force_ignores_one_step_impulses():
    from qddhand.proto import messages as msg
    from qddhand.services.physics.judges import make_judge

    spec = {"kind": "grasp", "object": "egg", "t_ref_s": 0.0, "max_contact_force_n": 25.0}
    raw = make_judge(spec, 1e-3)
    win = make_judge({**spec, "contact_window_s": 0.005}, 1e-3)
    for k in range(100):
        f = 300.0 if k == 50 else 10.0  # one 1 ms spike: a 0.29 N s impulse
        o = msg.ObjectState(
            name="egg", position_m=(0, 0, 0.1), orientation_xyzw=(0, 0, 0, 1), contact_force_n=f
        )
        t = msg.GroundTruth(
            tick=k,
            t_ns=k * 1_000_000,
            wrist_position_m=(0, 0, 0.25),
            fingertip_m=((0, 0), (0, 0)),
            joint_angle_rad=((0, 0), (0, 0)),
            scale_force_n=0.0,
            finger_contact_force_n=(0, 0),
            objects=(o,),
        )
        raw.observe(t)
        win.observe(t)
    ok_raw, _, _ = raw.evaluate()
    ok_win, why, m = win.evaluate()
    assert not ok_raw
    assert m["peak_contact_force_window_n"] == pytest.approx(10.0 + 290.0 / 5)
    assert m["peak_contact_force_n"] == 300.0
    assert not ok_win and "5 ms mean" in why  # 68 N averaged over 5 ms is still too much
