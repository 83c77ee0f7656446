"""``qddhand export REC --ros2 -o OUT.mcap`` on a real press run, read back by two decoders
that share no code with the export's writer: rosbags' AnyReader (the bag as ``ros2 bag``
sees it) and mcap-ros2-support's decoder (its own parser of the ros2msg schemas). Values
are checked against the source recording: every key's JSON, the joint states against the
coordinator's own estimates, the TF chain against the fingertip points and ground truth."""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from test_foxglove_export import quat_matrix

from qddhand.proto import keys
from qddhand.recorder.cli import main
from qddhand.recorder.reader import open_recording
from qddhand.recorder.ros2_messages import ros_name


@pytest.fixture(scope="module")
def export(press_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2") / "press.ros2.mcap"
    assert main(["export", str(press_recording), "--ros2", "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def bag(export):
    """topic -> [(log_ns, message)] and topic -> type, as rosbags reads the export."""
    msgs, types = defaultdict(list), {}
    with AnyReader([export]) as r:
        for c in r.connections:
            types[c.topic] = c.msgtype
        for c, t, raw in r.messages():
            msgs[c.topic].append((t, r.deserialize(raw, c.msgtype)))
    return msgs, types


def test_every_key_is_json_on_its_ros_name_equal_to_the_recording(press_recording, bag):
    msgs, types = bag
    rec = open_recording(press_recording)
    src = defaultdict(list)
    for key, log_ns, msg in rec.decoded():
        src[ros_name(key)].append((log_ns, msg.to_wire()))
    assert ros_name("hand/h0/finger/0/encoder") == "/hand/h0/finger0/encoder"
    hid = rec.session["hand_id"]  # the verdict and events: what the live bridge publishes
    assert {f"/hand/{hid}/verdict", f"/hand/{hid}/event/coordinator"} <= set(src)
    for topic, want in src.items():
        assert types[topic] == "std_msgs/msg/String"
        got = [(t, json.loads(x.data)) for t, x in msgs[topic]]
        assert got == [(t, json.loads(json.dumps(w))) for t, w in want], topic


def test_joint_states_are_the_coordinators_estimates_and_near_the_truth(press_recording, bag):
    msgs, types = bag
    rec = open_recording(press_recording)
    hid = rec.session["hand_id"]
    assert types[f"/hand/{hid}/joint_states"] == "sensor_msgs/msg/JointState"
    joints = {}  # (tick, finger) -> positions
    for t, js in msgs[f"/hand/{hid}/joint_states"]:
        assert t == js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec
        f = int(js.name[0][len("finger")])
        assert list(js.name) == [f"finger{f}_joint1", f"finger{f}_joint2"]
        joints[(t // 1_000_000, f)] = np.array(js.position)
    states = [msg for _, _, msg in rec.decoded([keys.state(hid)])]
    truths = {msg.tick: msg for _, _, msg in rec.decoded([keys.truth(hid)])}
    assert len(states) > 50
    for s in states:
        for f in range(2):
            np.testing.assert_allclose(joints[(s.tick, f)], s.theta_rad[f], rtol=0, atol=1e-9)
            np.testing.assert_allclose(
                joints[(s.tick, f)], truths[s.tick].joint_angle_rad[f], rtol=0, atol=2e-3
            )


def _pose(tf):
    tr, q = tf.transform.translation, tf.transform.rotation
    return quat_matrix((q.x, q.y, q.z, q.w)), np.array([tr.x, tr.y, tr.z])


def test_the_tf_chain_ends_at_the_fingertip_point_near_the_truth(press_recording, bag):
    msgs, _ = bag
    hid = open_recording(press_recording).session["hand_id"]
    ((_, static),) = msgs["/tf_static"]
    fixed = {tf.child_frame_id: (tf.header.frame_id, _pose(tf)) for tf in static.transforms}
    assert {"finger0", "finger1", "finger0/tip", "finger1/tip"} <= set(fixed)
    tips = {(t, f): p for f in range(2) for t, p in msgs[f"/hand/{hid}/finger{f}/tip"]}
    truth = {(t, f): p for f in range(2) for t, p in msgs[f"/hand/{hid}/truth/finger{f}/tip"]}
    checked = 0
    for t, tfm in msgs["/tf"][::97]:
        moving = {tf.child_frame_id: (tf.header.frame_id, _pose(tf)) for tf in tfm.transforms}
        if "palm" in moving:  # world -> palm from the truth's wrist
            continue
        (f,) = {int(c[len("finger")]) for c in moving}
        chain = {**fixed, **moving}
        rot, pos = np.eye(3), np.zeros(3)
        frame = f"finger{f}/tip"
        path = []
        while frame != "palm":
            parent, p = chain[frame]
            path.append(p)
            frame = parent
        for r, p in reversed(path):
            pos, rot = pos + rot @ p, rot @ r
        pt = tips[(t, f)]
        assert pt.header.frame_id == "palm"
        np.testing.assert_allclose(pos, [pt.point.x, pt.point.y, pt.point.z], atol=1e-9)
        tr = truth[(t, f)].point
        np.testing.assert_allclose(pos, [tr.x, tr.y, tr.z], atol=2e-3)
        checked += 1
    assert checked > 5


def test_mcap_ros2_support_decodes_every_message_the_same(export, bag):
    msgs, _ = bag
    seen = defaultdict(int)
    with open(export, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        assert r.get_header().profile == "ros2"
        assert {s.encoding for s in r.get_summary().schemas.values()} == {"ros2msg"}
        for _, ch, _msg, dec in r.iter_decoded_messages(log_time_order=True):
            assert ch.message_encoding == "cdr"
            _, ref = msgs[ch.topic][seen[ch.topic]]
            seen[ch.topic] += 1
            if hasattr(ref, "data"):
                assert dec.data == ref.data
            elif hasattr(ref, "position"):
                assert list(dec.name) == list(ref.name)
                assert list(dec.position) == list(ref.position)
                assert list(dec.effort) == list(ref.effort)
            elif hasattr(ref, "point"):
                assert (dec.point.x, dec.point.y, dec.point.z) == (
                    ref.point.x,
                    ref.point.y,
                    ref.point.z,
                )
            else:
                a = [(t.child_frame_id, t.transform.rotation.y) for t in dec.transforms]
                assert a == [(t.child_frame_id, t.transform.rotation.y) for t in ref.transforms]
    assert seen == {t: len(v) for t, v in msgs.items()}


def test_metadata_and_attachments_are_carried_over(press_recording, export):
    with open(export, "rb") as f:
        r = make_reader(f)
        names = [x.name for x in r.iter_metadata()]
        attachments = [a.name for a in r.iter_attachments()]
    src = open_recording(press_recording)
    assert set(src.metadata) < set(names) and "exported" in names
    assert attachments == list(src.attachments)
