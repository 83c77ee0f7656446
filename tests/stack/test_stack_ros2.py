"""The ROS 2 bridge (compose.ros2.yaml) checked from outside by an independent rmw_zenoh
client, zenoh-ros2-sdk: it computes the type hashes from the ROS 2 message definitions
written out below (not rosbags' typestore, which the bridge uses), finds the bridge's topics
by their liveliness tokens (``ros2 topic list``), decodes its joint states, verdict and
events and publishes a fingertip target that moves the finger, while bad messages (another
frame, bad CDR, another type, an unknown type, another definition's hash) are refused and
counted."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import REPO, start_run, wait_for

from qddhand.proto import keys
from qddhand.recorder.reader import open_recording

pytestmark = pytest.mark.stack

#: The ROS 2 (Jazzy) definitions the client needs, as the ROS packages ship them.
MSGS = {
    "builtin_interfaces/msg/Time.msg": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header.msg": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "sensor_msgs/msg/JointState.msg": (
        "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n"
    ),
    "geometry_msgs/msg/Point.msg": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/PointStamped.msg": "std_msgs/Header header\ngeometry_msgs/Point point\n",
    "std_msgs/msg/String.msg": "string data\n",
    "qddhand_test/msg/Unknown.msg": "int32 x\n",  # a type no ROS 2 distribution has
}
TARGET_M = (-0.0254, -0.0929)  # finger 0's new fingertip target, its plane = palm x-z


@pytest.fixture
def sdk(tmp_path, monkeypatch):
    """zenoh-ros2-sdk with the definitions above (it would clone them from the web)."""
    for rel, text in MSGS.items():
        p = tmp_path / "msgs" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    import zenoh_ros2_sdk as z
    from zenoh_ros2_sdk import message_registry

    monkeypatch.setattr(message_registry, "_registry", None)
    z.get_registry(str(tmp_path / "msgs"))
    yield z
    if z.ZenohSession._instance is not None:
        z.ZenohSession._instance.close()


def test_a_ros2_client_reads_joint_states_and_moves_a_finger(sdk, hand_id, port, tmp_path):
    rec = tmp_path / "hold.mcap"
    compose = ("-f", str(REPO / "compose.yaml"), "-f", str(REPO / "compose.ros2.yaml"))
    p = start_run(
        hand_id,
        port,
        tmp_path,
        *compose,
        "--set",
        "duration_s=4",
        "--set",
        "success.tol_m=1",
        "--record-path",
        str(rec),
        scenario="hold",
    )
    ns = f"/hand/{hand_id}"
    got: list = []
    strings: dict[str, list] = {"verdict": [], "event/coordinator": []}
    try:
        subs = [
            sdk.ROS2Subscriber(
                topic=f"{ns}/joint_states",
                msg_type="sensor_msgs/msg/JointState",
                callback=got.append,
                router_port=port,
            )
        ] + [
            sdk.ROS2Subscriber(
                topic=f"{ns}/{name}",
                msg_type="std_msgs/msg/String",
                callback=lambda s, into=into: into.append(json.loads(s.data)),
                router_port=port,
            )
            for name, into in strings.items()
        ]
        wait_for(lambda: len(got) >= 20, 60, "the bridge's joint states")
        want = {
            f"{ns}/joint_states": ["sensor_msgs/msg/JointState"],
            f"{ns}/finger0/target": ["geometry_msgs/msg/PointStamped"],
            f"{ns}/verdict": ["std_msgs/msg/String"],
        }

        def listed():  # one liveliness query may come back short on a loaded machine
            topics = dict(sdk.get_topic_names_and_types(router_port=port, timeout=2.0))
            return topics if set(want) <= set(topics) else None

        topics = wait_for(listed, 20, "the bridge's topics in the ROS graph")
        assert {t: topics[t] for t in want} == want
        pub = sdk.ROS2Publisher(
            topic=f"{ns}/finger0/target",
            msg_type="geometry_msgs/msg/PointStamped",
            router_port=port,
        )
        Header, Time, Point = (
            sdk.get_message_class(t)
            for t in (
                "std_msgs/msg/Header",
                "builtin_interfaces/msg/Time",
                "geometry_msgs/msg/Point",
            )
        )
        pub.publish(
            header=Header(stamp=Time(sec=0, nanosec=0), frame_id="world"),  # refused
            point=Point(x=TARGET_M[0], y=0.0, z=TARGET_M[1]),
        )
        pub.pub.put(b"\x00\x01\x00\x00not a PointStamped")  # refused: bad CDR
        bad = [  # refused: another type, an unknown type, another definition's hash
            sdk.ROS2Publisher(topic=f"{ns}/finger0/target", router_port=port, **kw)
            for kw in (
                {"msg_type": "std_msgs/msg/String"},
                {"msg_type": "qddhand_test/msg/Unknown"},
                {"msg_type": "geometry_msgs/msg/PointStamped", "type_hash": "RIHS01_" + "0" * 64},
            )
        ]
        bad[0].publish(data="palm 0 0 0")
        bad[1].publish(x=1)
        bad[2].publish(
            header=Header(stamp=Time(sec=0, nanosec=0), frame_id="palm"),
            point=Point(x=TARGET_M[0], y=0.0, z=TARGET_M[1]),
        )
        pub.publish(
            header=Header(stamp=Time(sec=0, nanosec=0), frame_id="palm"),
            point=Point(x=TARGET_M[0], y=0.0, z=TARGET_M[1]),
        )
        out, _ = p.communicate(timeout=180)
        assert p.returncode == 0, out
        wait_for(lambda: strings["verdict"], 10, "the verdict on the ROS topic")
        for x in [*subs, pub, *bad]:
            x.close()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()

    r = open_recording(rec)
    states = {s.tick: s for _, _, s in r.decoded([keys.state(hand_id)])}
    # what the client decoded is the coordinator's own joint estimate of that tick
    for js in got[:: max(len(got) // 50, 1)]:
        tick = (js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec) // 1_000_000
        f = int(js.name[0][len("finger")])
        np.testing.assert_allclose(js.position, states[tick].theta_rad[f], rtol=0, atol=1e-9)
    last = states[max(states)]
    assert last.x_d_m[0] == pytest.approx(TARGET_M, abs=1e-9)
    truth = [t for _, _, t in r.decoded([keys.truth(hand_id)])][-1]
    assert np.hypot(*np.subtract(truth.fingertip_m[0], TARGET_M)) < 2e-3
    events = [e.detail for _, _, e in r.decoded([keys.event(hand_id, "coordinator")])]
    assert any(d.startswith("target finger 0") for d in events), events
    # the verdict and events as the bridge published them: the recording's JSON wire maps
    (verdict,) = [v.to_wire() for _, _, v in r.decoded([keys.verdict(hand_id)])]
    assert strings["verdict"] == [json.loads(json.dumps(verdict))]
    assert any(e["detail"].startswith("target finger 0") for e in strings["event/coordinator"])
    health = [h for _, _, h in r.decoded([keys.health(hand_id, "ros2_bridge")])]
    assert health[-1].rejected == 5
    log = (tmp_path / "ros2_bridge.log").read_text()
    refused = [ln for ln in log.splitlines() if "refused ROS message" in ln]
    assert len(refused) == 5 and "frame_id 'world'" in refused[0], log
    for why in (
        "on /hand/",  # (every line names the topic)
        ": type std_msgs/msg/String: the topic takes geometry_msgs/msg/PointStamped",
        "unknown type qddhand_test/msg/Unknown",
        "type hash RIHS01_000",
    ):
        assert sum(why in ln for ln in refused) == (5 if why == "on /hand/" else 1), (why, log)
