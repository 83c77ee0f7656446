"""qddhand messages as ROS 2 messages: the one mapping the ROS 2 export and the live ROS 2
bridge share (docs/how-to/use-with-ros2.md, docs/design.md §6.1).

Types come from rosbags' typestore of ROS 2 Jazzy (its message definitions, CDR
serialisation and RIHS01 type hashes); rosbags is the optional extra ``qddhand[ros2]``,
imported on first use (:func:`typestore`), so the rest of qddhand never needs it.

Topics (``{ns}`` is :func:`namespace` of the hand id: ``/hand/h0``):

- ``{ns}/joint_states`` (``sensor_msgs/msg/JointState``): one per encoder reading, the
  reading's finger's two joints ``fingerN_joint1``, ``fingerN_joint2``: position theta = D q
  with q = counts x 2 pi / CPR (what the coordinator estimates, never ground truth), velocity
  D x the board's velocity estimate, effort the joint torques D^-T x the applied motor
  torques (N m); stamp = the reading's control time (realtime: the bridge's clock);
- ``/tf`` and ``/tf_static`` (``tf2_msgs/msg/TFMessage``): the frames of recorder.scene
  (palm, fingerN, fingerN/link1, fingerN/link2, fingerN/tip); static: palm -> fingerN and
  fingerN/link2 -> fingerN/tip; per reading: fingerN -> link1 -> link2 from its joint angles;
- ``{ns}/fingerN/tip`` (``geometry_msgs/msg/PointStamped``, frame ``palm``): the fingertip
  FK(theta) of each reading, in the palm frame;
- ``{ns}/verdict`` and ``{ns}/event/<source>`` (``std_msgs/msg/String``, :func:`as_json`):
  the verdict and the events as their wire map in JSON (``{"passed": true, "reason": ...,
  "metrics": {...}, ...}``), as the export writes every key;
- the bridge's input ``{ns}/fingerN/target`` (``geometry_msgs/msg/PointStamped``, frame
  ``palm`` or empty): a fingertip target (:func:`target_in_plane`); a sample of another
  type or type hash is refused (:func:`check_type`).

A key's ROS name (:func:`ros_name`) keeps its chunks, ``-`` as ``_`` and a chunk that is a
number joined to the one before it: ``hand/h0/finger/0/encoder`` -> ``/hand/h0/finger0/encoder``
(a ROS name's token may not start with a digit).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.transmission import Differential
from qddhand.proto import messages as m
from qddhand.recorder import scene

JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
STRING = "std_msgs/msg/String"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
#: How far off a finger's plane a target may lie (it reaches only points in it), m.
PLANE_TOLERANCE_M = 0.002
EXTRA_HINT = "the ROS 2 tools need the ros2 extra: pip install 'qddhand[ros2]'"


class Ros2Unavailable(RuntimeError):
    """rosbags (the ``ros2`` extra) is not installed."""


@functools.cache
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy typestore (Ros2Unavailable without the ``ros2`` extra)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise Ros2Unavailable(EXTRA_HINT) from None
    return get_typestore(Stores.ROS2_JAZZY)


@functools.cache
def msgdef(typename: str) -> str:
    """The ``ros2msg`` definition text of ``typename`` with its dependencies (MCAP schema
    data, as ``ros2 bag record`` writes it)."""
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text


@functools.cache
def type_hash(typename: str) -> str:
    """``RIHS01_<sha256>``: the type's ROS 2 type description hash (rmw_zenoh's key)."""
    return typestore().hash_rihs01(typename)


def check_type(typename: str, announced_hash: str, want: str) -> None:
    """ValueError unless a sample announced as ``typename`` with ``announced_hash`` is a
    ``want``: another type (known to ROS 2 Jazzy or not) or ``want`` of another definition
    (another hash) is refused."""
    if typename != want:
        known = "type" if typename in typestore().types else "unknown type"
        raise ValueError(f"{known} {typename}: the topic takes {want}")
    if announced_hash != type_hash(want):
        raise ValueError(
            f"type hash {announced_hash}: not the definition of {want} in ROS 2 Jazzy"
            f" ({type_hash(want)})"
        )


def serialize(msg: Any, typename: str) -> bytes:
    """CDR (little-endian, with its 4-byte encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, typename))


def deserialize(data: bytes, typename: str) -> Any:
    return typestore().deserialize_cdr(data, typename)


def _t(name: str) -> Any:
    return typestore().types[name]


# -- names ----------------------------------------------------------------------------
def _token(chunk: str) -> str:
    return chunk.replace("-", "_")


def ros_name(key: str) -> str:
    """The ROS topic name of a Zenoh key (see the module docstring)."""
    out: list[str] = []
    for chunk in key.split("/"):
        if chunk.isdigit() and out:
            out[-1] += chunk
        else:
            out.append(_token(chunk) if not chunk[:1].isdigit() else "_" + _token(chunk))
    return "/" + "/".join(out)


def namespace(hand_id: str) -> str:
    """The hand's ROS namespace: ``/hand/<id>``."""
    return ros_name(f"hand/{hand_id}")


def joint_names(finger: int) -> list[str]:
    return [f"finger{finger}_joint1", f"finger{finger}_joint2"]


# -- builders -------------------------------------------------------------------------
def stamp(t_ns: int) -> Any:
    return _t("builtin_interfaces/msg/Time")(
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
    )


def header(t_ns: int, frame: str = "") -> Any:
    return _t("std_msgs/msg/Header")(stamp=stamp(t_ns), frame_id=frame)


class HandMapping:
    """The ROS 2 view of one hand (its parameters): joint states, frames and fingertips
    from encoder readings."""

    def __init__(self, params: HandParams) -> None:
        self.params = params
        self.diff = Differential.from_params(params)
        self.rad_per_count = 2.0 * math.pi / params.encoder_cpr
        self.kin = [FingerKinematics.from_params(f) for f in params.fingers]

    def joints(self, enc: m.EncoderReading) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(theta, thetadot, joint torque) of the reading's finger."""
        q = np.asarray(enc.counts, dtype=float) * self.rad_per_count
        theta = self.diff.joint_from_motor(q)
        return (
            theta,
            self.diff.joint_from_motor(enc.velocity_rad_s),
            self.diff.joint_torque_from_motor_torque(enc.applied_torque_nm),
        )

    def joint_state(self, enc: m.EncoderReading, t_ns: int) -> Any:
        theta, thetadot, effort = self.joints(enc)
        return _t(JOINT_STATE)(
            header=header(t_ns),
            name=joint_names(enc.finger),
            position=np.asarray(theta, dtype=np.float64),
            velocity=np.asarray(thetadot, dtype=np.float64),
            effort=np.asarray(effort, dtype=np.float64),
        )

    def _frames(self, finger: int, theta: Sequence[float]) -> tuple[scene.Frame, ...]:
        angles = [(0.0, 0.0)] * self.params.n_fingers
        angles[finger] = (float(theta[0]), float(theta[1]))
        return scene.hand_frames(self.params, (0.0, 0.0, 0.0), angles)

    def static_tf(self) -> Any:
        """palm -> fingerN and fingerN/link2 -> fingerN/tip of every finger."""
        frames = scene.hand_frames(self.params, (0.0, 0.0, 0.0), [(0.0, 0.0)] * len(self.kin))
        fixed = [fr for fr in frames if fr.parent == scene.PALM and fr.child != scene.PALM] + [
            fr for fr in frames if fr.child.endswith("/tip")
        ]
        return tf_message(fixed, 0)

    def tf(self, enc: m.EncoderReading, t_ns: int) -> Any:
        """fingerN -> link1 -> link2 of the reading's finger."""
        theta, _, _ = self.joints(enc)
        f = enc.finger
        wanted = {scene.finger_frame(f, "link1"), scene.finger_frame(f, "link2")}
        return tf_message([fr for fr in self._frames(f, theta) if fr.child in wanted], t_ns)

    def tip(self, enc: m.EncoderReading, t_ns: int) -> Any:
        """The fingertip FK(theta) in the palm frame."""
        theta, _, _ = self.joints(enc)
        return point_stamped(
            self.params.fingers[enc.finger].in_palm(self.kin[enc.finger].fk(theta)), t_ns
        )

    def target_in_plane(self, finger: int, msg: Any) -> tuple[float, float]:
        """A PointStamped fingertip target as (x, y) in finger ``finger``'s plane (hand frame,
        m, what the coordinator's Cartesian targets are); ValueError saying why not: a frame
        other than ``palm`` (or empty), a number that is not finite, a point off the plane."""
        frame = msg.header.frame_id
        if frame not in ("", scene.PALM):
            raise ValueError(f"frame_id {frame!r}: targets are in the palm frame ('palm' or '')")
        p = (float(msg.point.x), float(msg.point.y), float(msg.point.z))
        if not all(math.isfinite(v) for v in p):
            raise ValueError(f"point {p} is not finite")
        fp = self.params.fingers[finger]
        xy = fp.in_plane(p)
        off = math.dist(fp.in_palm(xy), p)
        if off > PLANE_TOLERANCE_M:
            raise ValueError(
                f"point {p} is {off * 1000:.1f} mm off finger {finger}'s plane "
                f"(at most {PLANE_TOLERANCE_M * 1000:g} mm)"
            )
        return xy


def _transform(fr: scene.Frame, t_ns: int) -> Any:
    p, q = fr.pose.position_m, fr.pose.orientation_xyzw
    return _t("geometry_msgs/msg/TransformStamped")(
        header=header(t_ns, fr.parent),
        child_frame_id=fr.child,
        transform=_t("geometry_msgs/msg/Transform")(
            translation=_t("geometry_msgs/msg/Vector3")(x=p[0], y=p[1], z=p[2]),
            rotation=_t("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def tf_message(frames: Sequence[scene.Frame], t_ns: int) -> Any:
    return _t(TF_MESSAGE)(transforms=[_transform(fr, t_ns) for fr in frames])


def point_stamped(p: Sequence[float], t_ns: int, frame: str = scene.PALM) -> Any:
    return _t(POINT_STAMPED)(
        header=header(t_ns, frame),
        point=_t("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2])),
    )


def json_string(msg: Any) -> Any:
    """A qddhand message as ``std_msgs/msg/String``: its wire map as JSON (``v`` included)."""
    return _t(STRING)(data=json.dumps(msg.to_wire(), sort_keys=True, separators=(",", ":")))


def as_json(key: str, msg: Any) -> tuple[str, Any]:
    """(topic, ``std_msgs/msg/String``) of a recorded key's message: the export's view of
    every key and the bridge's of the verdict and the events, so a bag and the live
    topics agree."""
    return ros_name(key), json_string(msg)
