"""JSON Schemas of the Foxglove well-known types the Foxglove views write, in their JSON
encoding (https://docs.foxglove.dev/docs/sdk/schemas): ``foxglove.FrameTransforms`` and
``foxglove.SceneUpdate``.

Foxglove recognises a well-known type by its schema name in any encoding; foxglove-sdk's
typed channels write protobuf only, so the views write these as JSON with these schemas
(every channel of an export is JSON + jsonschema). Field names and JSON forms are
Foxglove's (time as {sec, nsec}, enums as integers); of the primitives a SceneEntity can
hold, cubes, spheres and cylinders are declared in full, the ones never written (arrows,
lines, triangles, texts, models) as arrays of objects.
"""

from __future__ import annotations

from typing import Any

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"


def _object(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


def _numbers(title: str, names: str) -> dict[str, Any]:
    return _object(title, {n: {"type": "number"} for n in names})


def _time(title: str, sec_min: int | None) -> dict[str, Any]:
    sec: dict[str, Any] = {"type": "integer"}
    if sec_min is not None:
        sec["minimum"] = sec_min
    return _object(
        title, {"sec": sec, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}
    )


TIME = _time("time", 0)
DURATION = _time("duration", None)
VECTOR3 = _numbers("foxglove.Vector3", "xyz")
QUATERNION = _numbers("foxglove.Quaternion", "xyzw")
COLOR = _numbers("foxglove.Color", "rgba")
POSE = _object("foxglove.Pose", {"position": VECTOR3, "orientation": QUATERNION})


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


def _primitive(name: str, **extra: dict[str, Any]) -> dict[str, Any]:
    return _object(f"foxglove.{name}", {"pose": POSE, "size": VECTOR3, **extra, "color": COLOR})


FRAME_TRANSFORM = _object(
    "foxglove.FrameTransform",
    {
        "timestamp": TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": VECTOR3,
        "rotation": QUATERNION,
    },
)
SCENE_ENTITY = _object(
    "foxglove.SceneEntity",
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": _array(
            _object(
                "foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}}
            )
        ),
        "arrows": _array({"title": "foxglove.ArrowPrimitive", "type": "object"}),
        "cubes": _array(_primitive("CubePrimitive")),
        "spheres": _array(_primitive("SpherePrimitive")),
        "cylinders": _array(
            _primitive(
                "CylinderPrimitive", bottom_scale={"type": "number"}, top_scale={"type": "number"}
            )
        ),
        "lines": _array({"title": "foxglove.LinePrimitive", "type": "object"}),
        "triangles": _array({"title": "foxglove.TriangleListPrimitive", "type": "object"}),
        "texts": _array({"title": "foxglove.TextPrimitive", "type": "object"}),
        "models": _array({"title": "foxglove.ModelPrimitive", "type": "object"}),
    },
)
SCENE_ENTITY_DELETION = _object(
    "foxglove.SceneEntityDeletion",
    {
        "timestamp": TIME,
        "type": {"enum": [0, 1], "description": "0 MATCHING_ID, 1 ALL"},
        "id": {"type": "string"},
    },
)

#: schema name -> JSON Schema
SCHEMAS: dict[str, dict[str, Any]] = {
    FRAME_TRANSFORMS: _object(FRAME_TRANSFORMS, {"transforms": _array(FRAME_TRANSFORM)}),
    SCENE_UPDATE: _object(
        SCENE_UPDATE,
        {"deletions": _array(SCENE_ENTITY_DELETION), "entities": _array(SCENE_ENTITY)},
    ),
}
