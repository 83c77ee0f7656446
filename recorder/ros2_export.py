"""``qddhand export REC --ros2 -o OUT.mcap``: a recording as a ROS 2 bag in one MCAP file
(profile ``ros2``, schema encoding ``ros2msg``, message encoding ``cdr``), which
``ros2 bag play``/``info``, rosbags, Foxglove and PlotJuggler read (docs/design.md §6.1).

Channels (recorder.ros2_messages for the typed ones; ``{ns}`` is ``/hand/<id>``):

- ``{ns}/joint_states``, ``/tf``, ``/tf_static``, ``{ns}/fingerN/tip``: what the live bridge
  publishes, computed from every recorded encoder reading (every tick's);
- ``/tf`` also carries world -> palm at every ground truth (the wrist), and
  ``{ns}/truth/fingerN/tip`` (``geometry_msgs/msg/PointStamped``, frame ``palm``) the
  ground-truth fingertip;
- every recorded key as ``std_msgs/msg/String`` on its ROS name (``hand/h0/finger/0/encoder``
  -> ``/hand/h0/finger0/encoder``): the message's wire map as JSON, nothing lost; for the
  verdict and the events (``{ns}/verdict``, ``{ns}/event/<source>``) what the bridge
  publishes live (ros2_messages.as_json).

Log and header times are the recorded log times (lockstep: control time from 0). The
metadata records and attachments are copied verbatim, plus ``exported``; the file is written
as OUT.partial and renamed at the end, as the Foxglove export does.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import format as fmt
from qddhand.recorder import ros2_messages as rm
from qddhand.recorder import scene
from qddhand.recorder.export_target import export_input, partial_file
from qddhand.recorder.foxglove_export import EXPORTED
from qddhand.recorder.reader import Recording
from qddhand.recorder.resim import hand_params_of
from qddhand.recorder.selection import Selection
from qddhand.recorder.split_set import RecordingPath

PROFILE = "ros2"


@dataclasses.dataclass
class Ros2Export:
    """What :func:`export_ros2` wrote."""

    source: Path
    out: Path
    messages: int = 0  # ROS messages written
    topics: dict[str, str] = dataclasses.field(default_factory=dict)  # topic -> type
    notes: list[str] = dataclasses.field(default_factory=list)

    def summary(self) -> str:
        size_kib = self.out.stat().st_size / 1024
        typed = sorted(t for t, ty in self.topics.items() if ty != rm.STRING)
        lines = [
            f"wrote {self.out} ({size_kib:.0f} kB, ROS 2 bag): {self.messages} messages on "
            f"{len(self.topics)} topics; typed: {', '.join(typed) or '-'}; the others "
            f"{rm.STRING} (JSON)"
        ]
        return "\n".join(lines + [f"note: {n}" for n in self.notes])


class _Channels:
    """One ros2msg schema per type and one cdr channel per topic of an MCAP writer."""

    def __init__(self, writer: Writer, res: Ros2Export) -> None:
        self.w, self.res = writer, res
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def write(self, topic: str, typename: str, msg: Any, log_ns: int) -> None:
        cid = self.channels.get(topic)
        if cid is None:
            sid = self.schemas.get(typename)
            if sid is None:
                sid = self.schemas[typename] = self.w.register_schema(
                    typename, "ros2msg", rm.msgdef(typename).encode()
                )
            cid = self.channels[topic] = self.w.register_channel(topic, "cdr", sid)
            self.res.topics[topic] = typename
        self.w.add_message(cid, log_ns, rm.serialize(msg, typename), log_ns)
        self.res.messages += 1


def _copy_records(rec: Recording, w: Writer) -> None:
    with open(rec.path, "rb") as f:
        reader = make_reader(f)
        for r in reader.iter_metadata():
            w.add_metadata(r.name, r.metadata)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)


def export_ros2(
    path: RecordingPath, out: str | os.PathLike[str], selection: Selection | None = None
) -> Ros2Export:
    """Write the ROS 2 export of ``path`` (a recording or a split set: see the module
    docstring) to ``out``. Bad input
    raises RecordingError before ``out`` is touched; no rosbags: Ros2Unavailable."""
    rm.typestore()  # the ros2 extra, before anything is read or written
    selection = selection or Selection()
    src = export_input(path, out, selection)
    rec, dst, topics, start_ns, end_ns = src.rec, src.dst, src.topics, src.start_ns, src.end_ns
    res = Ros2Export(rec.path, dst)
    params = hand_params_of(rec, res.notes)
    hand = rm.HandMapping(params)
    hand_id = str(rec.session.get("hand_id") or keys.split(topics[0])[0])
    ns = rm.namespace(hand_id)
    truth_key = keys.truth(hand_id)
    with partial_file(dst) as partial, open(partial, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="qddhand")
        _copy_records(rec, w)
        w.add_metadata(
            EXPORTED,
            fmt.encode_metadata(
                {"source": str(rec.path), "format": "ros2", **dataclasses.asdict(selection)}
            ),
        )
        ch = _Channels(w, res)
        ch.write(rm.TF_STATIC_TOPIC, rm.TF_MESSAGE, hand.static_tf(), max(start_ns or 0, 0))
        for key, log_ns, msg in rec.decoded(topics, start_ns=start_ns, end_ns=end_ns):
            topic, text = rm.as_json(key, msg)
            ch.write(topic, rm.STRING, text, log_ns)
            if isinstance(msg, m.EncoderReading) and msg.finger < params.n_fingers:
                ch.write(
                    f"{ns}/joint_states", rm.JOINT_STATE, hand.joint_state(msg, log_ns), log_ns
                )
                ch.write(rm.TF_TOPIC, rm.TF_MESSAGE, hand.tf(msg, log_ns), log_ns)
                ch.write(
                    f"{ns}/finger{msg.finger}/tip",
                    rm.POINT_STAMPED,
                    hand.tip(msg, log_ns),
                    log_ns,
                )
            elif key == truth_key:
                _truth(ch, hand, ns, msg, log_ns)
        w.finish()
    return res


def _truth(ch: _Channels, hand: rm.HandMapping, ns: str, t: m.GroundTruth, log_ns: int) -> None:
    wrist = scene.Frame(scene.WORLD, scene.PALM, scene.Pose(tuple(map(float, t.wrist_position_m))))
    ch.write(rm.TF_TOPIC, rm.TF_MESSAGE, rm.tf_message([wrist], log_ns), log_ns)
    for f, xy in enumerate(t.fingertip_m[: hand.params.n_fingers]):
        p = hand.params.fingers[f].in_palm(xy)
        ch.write(f"{ns}/truth/finger{f}/tip", rm.POINT_STAMPED, rm.point_stamped(p, log_ns), log_ns)
