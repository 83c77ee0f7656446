"""qddhand messages on Foxglove channels (the export's and the live viewer's shared core).

Every channel is JSON with a JSON Schema (message encoding ``json``, schema encoding
``jsonschema``), on one ``foxglove.Context`` whose sinks (an MCAP writer, a WebSocket
server) write or serve it:

- each key as its own topic (``hand/h0/finger/0/encoder``), the message as its wire map
  (``to_wire()``: the msgpack payload as JSON, ``v`` included), schema ``qddhand.<NAME>``
  (its ``json_schema()``);
- ``/tf`` (``foxglove.FrameTransforms``): world -> palm -> fingerN -> fingerN/link1 ->
  fingerN/link2 -> fingerN/tip (recorder.scene), from each ground truth;
- ``/scene`` (``foxglove.SceneUpdate``): entities ``palm``, ``fingerN/link1``,
  ``fingerN/link2``, ``fingerN/tip`` and ``object/NAME`` for every scenario object, in the
  world frame, from each ground truth;
- ``/desired`` and ``/estimate`` (``foxglove.SceneUpdate``): the coordinator's desired and
  estimated fingertips (``CoordinatorState.x_d_m``, ``x_m``), spheres ``fingerN/desired`` and
  ``fingerN/estimate`` in the palm frame.

The scene topics are rate-limited by log time: one update per ``scene_period_ns`` each.
Schemas of the Foxglove types: recorder.foxglove_schemas.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import foxglove

from qddhand.hand_model.params import HandParams
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.recorder import format as fmt
from qddhand.recorder import foxglove_schemas as fs
from qddhand.recorder import scene
from qddhand.scenarios.loader import Scenario
from qddhand.scenarios.world_spec import WorldSpec

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
DESIRED_TOPIC = "/desired"
ESTIMATE_TOPIC = "/estimate"
#: Marker sphere diameter (desired and estimated fingertips), m.
MARKER_M = 0.008
#: RGBA per solid role and marker.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "palm": (0.55, 0.57, 0.6, 1.0),
    "link": (0.25, 0.45, 0.75, 1.0),
    "tip": (0.95, 0.6, 0.2, 1.0),
    "static": (0.6, 0.5, 0.4, 0.6),
    "scale": (0.35, 0.65, 0.4, 0.8),
    "dynamic": (0.85, 0.2, 0.2, 1.0),
    "desired": (0.1, 0.9, 0.3, 0.9),
    "estimate": (0.9, 0.1, 0.9, 0.9),
}
_SHAPE_FIELD = {"box": "cubes", "sphere": "spheres", "cylinder": "cylinders"}
_PRIMITIVES = ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")


def _time(log_ns: int) -> dict[str, int]:
    return {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _quat(q: scene.Quat) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def _pose(p: scene.Pose) -> dict[str, Any]:
    return {"position": _vec(p.position_m), "orientation": _quat(p.orientation_xyzw)}


def _color(role: str) -> dict[str, float]:
    r, g, b, a = COLORS[role]
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(log_ns: int, frame: str, solid: scene.Solid) -> dict[str, Any]:
    """A SceneEntity of one solid in ``frame`` (every primitive list present, as the schema
    asks; entities outside the world frame follow their frame)."""
    prim: dict[str, Any] = {
        "pose": _pose(solid.pose),
        "size": _vec(solid.size_m),
        "color": _color(solid.role),
    }
    if solid.shape == "cylinder":
        prim |= {"bottom_scale": 1.0, "top_scale": 1.0}
    entity: dict[str, Any] = {
        "timestamp": _time(log_ns),
        "frame_id": frame,
        "id": solid.id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame != scene.WORLD,
        "metadata": [],
    }
    entity |= {field: [] for field in _PRIMITIVES}
    entity[_SHAPE_FIELD[solid.shape]] = [prim]
    return entity


class FoxgloveLog:
    """Logs qddhand messages to Foxglove channels on one foxglove.Context: every key as a JSON
    channel with its JSON Schema (message encoding json, schema encoding jsonschema), and the
    3D scene (FrameTransforms + SceneUpdate) from ground truth and the coordinator state.

    ``scenario`` None: the hand without objects. Raises WorldSpecError (a ScenarioError) for
    a scenario whose world does not build."""

    def __init__(
        self,
        context: foxglove.Context,
        params: HandParams,
        scenario: Scenario | None,
        hand_id: str,
        *,
        scene_period_ns: int = 33_333_333,
    ) -> None:
        self.context = context
        self.params = params
        self.world = (
            WorldSpec.from_dict(scenario.world, n_fingers=params.n_fingers)
            if scenario
            else WorldSpec()
        )
        self.truth_key = keys.truth(hand_id)
        self.state_key = keys.state(hand_id)
        self.scene_period_ns = int(scene_period_ns)
        self.channels: dict[str, foxglove.Channel] = {}
        self.scene_updates = 0  # /tf + /scene pairs written
        self._next_ns: dict[str, int] = {}  # scene topic -> earliest log time of its next update

    def _new_channel(self, topic: str, name: str, schema: bytes) -> foxglove.Channel:
        ch = self.channels[topic] = foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=name, encoding=fmt.SCHEMA_ENCODING, data=schema),
            message_encoding="json",
            context=self.context,
        )
        return ch

    def _scene_log(self, topic: str, name: str, msg: dict[str, Any], log_ns: int) -> None:
        ch = self.channels.get(topic)
        if ch is None:
            ch = self._new_channel(topic, name, json.dumps(fs.SCHEMAS[name]).encode())
        ch.log(msg, log_time=log_ns)

    def _due(self, topic: str, log_ns: int) -> bool:
        """Whether ``topic`` is due an update at ``log_ns``: on average one per period (the
        next one is due a period after the last one was due, or after ``log_ns`` past a gap)."""
        due = self._next_ns.get(topic)
        if due is not None and log_ns < due:
            return False
        period = self.scene_period_ns
        late = due is None or log_ns >= due + period
        self._next_ns[topic] = log_ns + period if late else due + period
        return True

    def _served(self, topics: tuple[str, ...]) -> bool:
        """Whether any of ``topics`` is not advertised yet or has a sink (a client
        subscribed, an MCAP file): work for the others would be thrown away."""
        return any((ch := self.channels.get(t)) is None or ch.has_sinks() for t in topics)

    def wanted(self, key: str) -> bool:
        """Whether a message on ``key`` would reach a sink: a live bridge skips decoding
        the others."""
        if key == self.truth_key:
            return self._served((key, TF_TOPIC, SCENE_TOPIC))
        if key == self.state_key:
            return self._served((key, DESIRED_TOPIC, ESTIMATE_TOPIC))
        return self._served((key,))

    def log(self, key: str, msg, log_time_ns: int) -> None:
        """``msg`` (a proto message received or recorded on ``key``) at ``log_time_ns``; a
        ground truth or coordinator state of the hand also updates the scene when due.
        Nothing is built for a channel without a sink."""
        ch = self.channels.get(key)
        if ch is None:
            cls = type(msg)
            ch = self._new_channel(key, fmt.schema_name(cls), fmt.schema_data(cls))
        if ch.has_sinks():
            ch.log(msg.to_wire(), log_time=log_time_ns)
        if key == self.truth_key:
            if self._served((TF_TOPIC, SCENE_TOPIC)) and self._due(SCENE_TOPIC, log_time_ns):
                self._log_truth(msg, log_time_ns)
        elif (
            key == self.state_key
            and self._served((DESIRED_TOPIC, ESTIMATE_TOPIC))
            and self._due(DESIRED_TOPIC, log_time_ns)
        ):
            self._log_markers(msg, log_time_ns)

    def _log_truth(self, truth: m.GroundTruth, log_ns: int) -> None:
        frames = scene.hand_frames(self.params, truth.wrist_position_m, truth.joint_angle_rad)
        tf = [
            {
                "timestamp": _time(log_ns),
                "parent_frame_id": fr.parent,
                "child_frame_id": fr.child,
                "translation": _vec(fr.pose.position_m),
                "rotation": _quat(fr.pose.orientation_xyzw),
            }
            for fr in frames
        ]
        solids = scene.hand_solids(self.params, frames) + scene.object_solids(
            self.world, truth.objects
        )
        entities = [_entity(log_ns, scene.WORLD, s) for s in solids]
        self._scene_log(TF_TOPIC, fs.FRAME_TRANSFORMS, {"transforms": tf}, log_ns)
        self._scene_log(
            SCENE_TOPIC, fs.SCENE_UPDATE, {"deletions": [], "entities": entities}, log_ns
        )
        self.scene_updates += 1

    def _log_markers(self, state: m.CoordinatorState, log_ns: int) -> None:
        d = (MARKER_M,) * 3
        for topic, role, points in (
            (DESIRED_TOPIC, "desired", state.x_d_m),
            (ESTIMATE_TOPIC, "estimate", state.x_m),
        ):
            entities = [
                _entity(
                    log_ns,
                    scene.PALM,
                    scene.Solid(
                        scene.finger_frame(f, role),
                        "sphere",
                        d,
                        scene.Pose(self.params.fingers[f].in_palm(xy)),
                        role,
                    ),
                )
                for f, xy in enumerate(points)
            ]
            self._scene_log(topic, fs.SCENE_UPDATE, {"deletions": [], "entities": entities}, log_ns)
