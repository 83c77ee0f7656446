"""``qddhand export REC --foxglove -o OUT.mcap`` on a real hold_ball run, checked by an
independent read of the export with the ``mcap`` reader (not foxglove-sdk): encodings, every
JSON message against its JSON Schema, the 3D scene against the ground truth, metadata."""

from __future__ import annotations

import io
import json
import uuid
from collections import defaultdict

import jsonschema
import msgpack
import numpy as np
import pytest
from helpers import processes_with_env, recorded_run
from mcap.reader import make_reader

from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import load_params
from qddhand.launcher import free_port
from qddhand.recorder import synthetic
from qddhand.recorder.cli import main
from qddhand.recorder.foxglove_export import export_foxglove
from qddhand.recorder.reader import open_recording
from qddhand.recorder.selection import Selection
from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.world_spec import WorldSpec

SCENE_TOPICS = ("/tf", "/scene", "/desired", "/estimate")
MM = 1e-3


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A real lockstep hold_ball session (a ball on a stand between the fingertips)."""
    d = tmp_path_factory.mktemp("hold_ball")
    hid = "t" + uuid.uuid4().hex[:10]
    rec = recorded_run("hold_ball", d, "--hand-id", hid, "--port", str(free_port()))
    assert not processes_with_env("QDD_HAND_ID", hid)
    return rec, hid


@pytest.fixture(scope="module")
def export(run, tmp_path_factory):
    rec, _ = run
    out = tmp_path_factory.mktemp("fox") / "hold_ball.fox.mcap"
    assert main(["export", str(rec), "--foxglove", "-o", str(out)]) == 0
    return out


def read(path):
    """(summary, [(schema, channel, message, decoded JSON)]) in log-time order."""
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        msgs = [(s, c, m, json.loads(m.data)) for s, c, m in r.iter_messages(log_time_order=True)]
    return summary, msgs


def source(rec):
    """key -> [(log_ns, decoded message)] of the recording itself."""
    out = defaultdict(list)
    for key, log_ns, msg in open_recording(rec).decoded():
        out[key].append((log_ns, msg))
    return out


def quat_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def vec(d):
    return np.array([d["x"], d["y"], d["z"]])


def quat(d):
    return (d["x"], d["y"], d["z"], d["w"])


def test_every_channel_is_json_with_jsonschema_and_every_key_is_there(run, export):
    rec, _ = run
    summary, _ = read(export)
    counts = summary.statistics.channel_message_counts
    topics = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json", ch.topic
        assert schema.encoding == "jsonschema", ch.topic
        topics[ch.topic] = (schema.name, counts.get(cid, 0))
    src = open_recording(rec)
    for key, info in src.channels.items():
        assert topics[key] == (info.schema_name, info.count)
    assert set(topics) == set(src.channels) | set(SCENE_TOPICS)
    assert topics["/tf"][0] == "foxglove.FrameTransforms"
    assert {topics[t][0] for t in SCENE_TOPICS[1:]} == {"foxglove.SceneUpdate"}
    # one scene update per 1/30 s of the 3 s run
    assert abs(topics["/scene"][1] - 3.0 * 30) <= 2


def test_every_message_validates_against_its_schema_and_equals_the_recording(run, export):
    rec, _ = run
    summary, msgs = read(export)
    validators = {}
    for sid, s in summary.schemas.items():
        schema = json.loads(s.data)
        cls = jsonschema.validators.validator_for(schema)
        cls.check_schema(schema)
        validators[sid] = cls(schema)
    for s, c, m, doc in msgs:
        validators[s.id].validate(doc)
        assert m.publish_time == m.log_time, c.topic
    src = open_recording(rec)
    exported = defaultdict(list)
    for _, c, m, doc in msgs:
        exported[c.topic].append((m.log_time, doc))
    recorded = defaultdict(list)
    for key, log_ns, _, data in src.messages():
        recorded[key].append((log_ns, msgpack.unpackb(data)))
    for key in src.channels:
        assert exported[key] == recorded[key], key  # same log times, same content (v too)


def test_the_scene_matches_the_ground_truth_within_1_mm(run, export):
    rec, hid = run
    _, msgs = read(export)
    src = source(rec)
    truth = dict(src[f"hand/{hid}/truth"])
    state = dict(src[f"hand/{hid}/coordinator/state"])
    params = load_params(None)
    world = WorldSpec.from_dict(load_scenario("hold_ball").world)
    fk = [FingerKinematics.from_params(f) for f in params.fingers]
    scenes = [(m.log_time, doc) for _, c, m, doc in msgs if c.topic == "/scene"]
    tfs = {m.log_time: doc for _, c, m, doc in msgs if c.topic == "/tf"}
    assert len(scenes) > 80 and set(tfs) == {t for t, _ in scenes}
    for log_ns, doc in scenes:
        t = truth[log_ns]
        wrist = np.array(t.wrist_position_m)
        ents = {e["id"]: e for e in doc["entities"]}
        objects = {f"object/{o.name}" for o in world.objects}
        assert set(ents) == {"palm"} | objects | {
            f"finger{f}/{p}" for f in range(2) for p in ("link1", "link2", "tip")
        }
        assert {e["frame_id"] for e in ents.values()} == {"world"}
        palm = ents["palm"]["cubes"][0]
        assert np.allclose(vec(palm["size"])[:2], params.base_size_m)
        for f in range(2):
            tip_truth = wrist + np.array([t.fingertip_m[f][0], 0.0, t.fingertip_m[f][1]])
            tip = vec(ents[f"finger{f}/tip"]["spheres"][0]["pose"]["position"])
            assert np.linalg.norm(tip - tip_truth) < MM
            # links: boxes between the joints of FK(theta), their long (z) axis along the link
            j1, elbow, end = (
                wrist + np.array([p[0], 0.0, p[1]]) for p in fk[f].link_points(t.joint_angle_rad[f])
            )
            for part, a, b in (("link1", j1, elbow), ("link2", elbow, end)):
                box = ents[f"finger{f}/{part}"]["cubes"][0]
                centre = vec(box["pose"]["position"])
                assert np.linalg.norm(centre - (a + b) / 2) < MM
                axis = quat_matrix(quat(box["pose"]["orientation"])) @ [0.0, 0.0, 1.0]
                assert np.allclose(axis, (a - b) / np.linalg.norm(a - b), atol=1e-6)
            # the /tf chain world -> ... -> fingerN/tip lands on the true fingertip too
            pose_r, pose_p = np.eye(3), np.zeros(3)
            chain = {tr["child_frame_id"]: tr for tr in tfs[log_ns]["transforms"]}
            names = ["palm", f"finger{f}", f"finger{f}/link1", f"finger{f}/link2", f"finger{f}/tip"]
            for parent, name in zip(["world", *names], names, strict=False):
                tr = chain[name]
                assert tr["parent_frame_id"] == parent
                pose_p = pose_p + pose_r @ vec(tr["translation"])
                pose_r = pose_r @ quat_matrix(quat(tr["rotation"]))
            assert np.linalg.norm(pose_p - tip_truth) < MM
        seen = {o.name: o for o in t.objects}
        assert "ball" in seen
        for o in world.objects:
            sphere_or_box = ents[f"object/{o.name}"]
            prim = (sphere_or_box["spheres"] or sphere_or_box["cubes"])[0]
            at = seen[o.name].position_m if o.name in seen else o.position_m
            assert np.linalg.norm(vec(prim["pose"]["position"]) - at) < MM, o.name
        assert ents["object/ball"]["spheres"][0]["size"]["x"] == pytest.approx(0.040)
    desired = [(m.log_time, doc) for _, c, m, doc in msgs if c.topic == "/desired"]
    assert len(desired) > 80
    for log_ns, doc in desired:
        for f, e in enumerate(doc["entities"]):
            assert e["id"] == f"finger{f}/desired" and e["frame_id"] == "palm"
            p = vec(e["spheres"][0]["pose"]["position"])
            assert np.allclose(p, [state[log_ns].x_d_m[f][0], 0.0, state[log_ns].x_d_m[f][1]])


def test_metadata_verdict_and_attachments_carried_over(run, export):
    rec, _ = run
    with open(rec, "rb") as f:
        r = make_reader(f)
        meta = {x.name: x.metadata for x in r.iter_metadata()}
        att = {a.name: a.data for a in r.iter_attachments()}
    with open(export, "rb") as f:
        r = make_reader(f)
        out_meta = {x.name: x.metadata for x in r.iter_metadata()}
        out_att = {a.name: a.data for a in r.iter_attachments()}
    assert {"session", "hand_params", "outcome"} <= set(meta)
    for name, m in meta.items():
        assert out_meta[name] == m, name
    assert json.loads(out_meta["outcome"]["passed"]) is True
    assert json.loads(out_meta["exported"]["source"]) == str(rec)
    assert out_att == att and "hold_ball.toml" in att


def test_a_selection_exports_its_keys_and_window(run, tmp_path):
    rec, hid = run
    out = tmp_path / "part.mcap"
    sel = Selection(keys=("*/truth",), start_s=1.0, end_s=2.0)
    stream = io.StringIO()
    res = export_foxglove(rec, out, sel, progress=True, stream=stream)
    summary, msgs = read(out)
    assert {c.topic for c in summary.channels.values()} == {f"hand/{hid}/truth", "/tf", "/scene"}
    assert all(1_000_000_000 <= m.log_time < 2_000_000_000 for _, _, m, _ in msgs)
    assert res.messages == 1000 and res.scene_updates == 30
    assert "export 100.0%" in stream.getvalue()
    assert f"{res.messages} messages" in res.summary()


def test_the_scale_of_press_is_at_its_reported_pose(press_recording, tmp_path):
    out = tmp_path / "press.fox.mcap"
    export_foxglove(press_recording, out)
    _, msgs = read(out)
    truth = {k: dict(v) for k, v in source(press_recording).items() if k.endswith("/truth")}
    (truth,) = truth.values()
    for _, c, m, doc in msgs:
        if c.topic == "/scene":
            (scale,) = [e for e in doc["entities"] if e["id"] == "object/scale"]
            at = vec(scale["cubes"][0]["pose"]["position"])
            assert np.linalg.norm(at - truth[m.log_time].objects[0].position_m) < MM


def test_a_session_whose_scenario_does_not_load_exports_the_hand(tmp_path):
    rec = tmp_path / "s.mcap"
    synthetic.write_session(rec, ticks=100)  # its attached press.toml is a stub
    res = export_foxglove(rec, tmp_path / "s.fox.mcap")
    assert "the scene has no objects" in res.notes[0]
    scenes = [doc for _, c, _, doc in read(tmp_path / "s.fox.mcap")[1] if c.topic == "/scene"]
    assert len(scenes) == res.scene_updates == 3  # at 0, 34 and 67 ms of 100 ms at 30 Hz
    assert {e["id"] for e in scenes[0]["entities"]} == {"palm"} | {
        f"finger{f}/{p}" for f in range(2) for p in ("link1", "link2", "tip")
    }


@pytest.fixture
def session(tmp_path):
    p = tmp_path / "s.mcap"
    synthetic.write_session(p, ticks=20)
    return p


@pytest.mark.parametrize(
    "argv, match",
    [
        (["export", "{tmp}/nope.mcap", "--foxglove", "-o", "{tmp}/o.mcap"], "no such recording"),
        (["export", "{tmp}/junk.mcap", "--foxglove", "-o", "{tmp}/o.mcap"], "not an MCAP file"),
        (["export", "{s}", "--foxglove", "-o", "{tmp}/nodir/o.mcap"], "does not exist"),
        (["export", "{s}", "--foxglove", "-o", "/proc/qdd-export.mcap"], "writ"),  # root too
        (["export", "{s}", "--foxglove", "-o", "{tmp}"], "is a directory"),
        (["export", "{s}", "--foxglove", "-o", "{s}"], "is the input"),
        (["export", "{s}", "--foxglove"], "give it with -o"),
        (["export", "{s}", "--csv", "{tmp}/csv", "-o", "{tmp}/o.mcap"], "-o is the file"),
        (["export", "{s}", "--foxglove", "-o", "{tmp}/o.mcap", "--keys", "x/*"], "leaves no"),
    ],
)
def test_bad_input_gives_one_error_line(argv, match, session, tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    before = session.read_bytes()
    code = main([x.format(s=session, tmp=tmp_path) for x in argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and match in err, err
    assert session.read_bytes() == before
    assert not list(tmp_path.glob("*.partial")) and not (tmp_path / "o.mcap").exists()
