"""The 3D scene of one hand and its scenario's objects, from the hand parameters and ground
truth: pure geometry for the Foxglove views (recorder.foxglove_log). Metres, quaternions
(x, y, z, w).

Geometry as physics builds it (services/physics/bodies.py): world Z up, a finger's plane
is world X-Z turned about world Z by its ``yaw_rad``. The palm does not rotate: its frame is
the world's axes at the wrist point (the palm-surface centre), so a point (x, y) of finger
f's plane is (x cos yaw, x sin yaw, y) in it (FingerParams.in_palm; (x, 0, y) for yaw 0).
Frame ``fingerN`` sits at joint 1 (its ``base_xy_m``), turned by yaw about the palm's z;
in it ``fingerN/link1`` turns about (0, -side, 0) by theta1, ``fingerN/link2`` by theta2
at L1 down link 1, and ``fingerN/tip`` is L2 down link 2 (FK's point, the fingertip
sphere's centre). Links are boxes hanging from their joint, the palm a plate on top of the
palm surface.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from qddhand.hand_model.maths import Quat, Vec3, yaw_quaternion
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.solids import LINK_THICKNESS_M, LINK_WIDTH_M, PALM_THICKNESS_M, TIP_RADIUS_M
from qddhand.proto import messages as m
from qddhand.scenarios.world_spec import ObjectSpec, WorldSpec

IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
WORLD = "world"
PALM = "palm"
#: Rotates a cylinder's own z axis (Foxglove's and PyBullet's) onto world Y, its axis in a
#: scenario (world_spec: "its axis is world Y").
CYLINDER_TO_Y: Quat = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))


@dataclasses.dataclass(frozen=True)
class Pose:
    position_m: Vec3
    orientation_xyzw: Quat = IDENTITY


@dataclasses.dataclass(frozen=True)
class Frame:
    """The pose of frame ``child`` in frame ``parent``."""

    parent: str
    child: str
    pose: Pose


@dataclasses.dataclass(frozen=True)
class Solid:
    """One body: ``shape`` box, sphere or cylinder (its axis along its own z), ``size_m`` its
    full extents along its own axes (diameters for a sphere and a cylinder's x, y), ``pose``
    in the world frame. ``role``: palm, link, tip, static, dynamic or scale."""

    id: str
    shape: str
    size_m: Vec3
    pose: Pose
    role: str


def finger_frame(finger: int, part: str = "") -> str:
    """``finger0``, ``finger0/link1``, ``finger0/link2``, ``finger0/tip``."""
    return f"finger{finger}/{part}" if part else f"finger{finger}"


def multiply(a: Quat, b: Quat) -> Quat:
    """The rotation ``a`` after ``b`` (Hamilton product, xyzw)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``v`` rotated by the unit quaternion ``q``."""
    x, y, z, _ = multiply(multiply(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose(a: Pose, b: Pose) -> Pose:
    """Pose ``b`` (given in the frame whose pose is ``a``) in ``a``'s parent frame."""
    r = rotate(a.orientation_xyzw, b.position_m)
    p = a.position_m
    return Pose(
        (p[0] + r[0], p[1] + r[1], p[2] + r[2]),
        multiply(a.orientation_xyzw, b.orientation_xyzw),
    )


def _joint(side: int, theta_rad: float) -> Quat:
    """A turn by ``theta_rad`` about (0, -side, 0)."""
    half = -side * theta_rad / 2.0
    return (0.0, math.sin(half), 0.0, math.cos(half))


def hand_frames(
    params: HandParams, wrist_m: Sequence[float], joint_angle_rad: Sequence[Sequence[float]]
) -> tuple[Frame, ...]:
    """world -> palm -> every finger's joint-1 frame -> link1 -> link2 -> tip, parents first."""
    out = [Frame(WORLD, PALM, Pose((float(wrist_m[0]), float(wrist_m[1]), float(wrist_m[2]))))]
    for f, finger in enumerate(params.fingers):
        t1, t2 = (float(a) for a in joint_angle_rad[f])
        base = Pose(finger.in_palm(finger.base_xy_m), yaw_quaternion(finger.yaw_rad))
        out += [
            Frame(PALM, finger_frame(f), base),
            Frame(
                finger_frame(f),
                finger_frame(f, "link1"),
                Pose((0.0, 0.0, 0.0), _joint(finger.side, t1)),
            ),
            Frame(
                finger_frame(f, "link1"),
                finger_frame(f, "link2"),
                Pose((0.0, 0.0, -finger.link1_m), _joint(finger.side, t2)),
            ),
            Frame(
                finger_frame(f, "link2"), finger_frame(f, "tip"), Pose((0.0, 0.0, -finger.link2_m))
            ),
        ]
    return tuple(out)


def world_poses(frames: Sequence[Frame]) -> dict[str, Pose]:
    """Every frame's pose in the world frame (``frames`` listed parents first)."""
    poses = {WORLD: Pose((0.0, 0.0, 0.0))}
    for fr in frames:
        poses[fr.child] = compose(poses[fr.parent], fr.pose)
    return poses


def hand_solids(params: HandParams, frames: Sequence[Frame]) -> tuple[Solid, ...]:
    """The palm plate, both links of every finger and the fingertip spheres (world frame)."""
    at = world_poses(frames)
    bx, by = params.base_size_m
    out = [
        Solid(
            PALM,
            "box",
            (bx, by, PALM_THICKNESS_M),
            compose(at[PALM], Pose((0.0, 0.0, PALM_THICKNESS_M / 2.0))),
            "palm",
        )
    ]
    d = 2.0 * TIP_RADIUS_M
    for f, finger in enumerate(params.fingers):
        for part, length in (("link1", finger.link1_m), ("link2", finger.link2_m)):
            name = finger_frame(f, part)
            centre = compose(at[name], Pose((0.0, 0.0, -length / 2.0)))
            out.append(Solid(name, "box", (LINK_THICKNESS_M, LINK_WIDTH_M, length), centre, "link"))
        tip = finger_frame(f, "tip")
        out.append(Solid(tip, "sphere", (d, d, d), at[tip], "tip"))
    return tuple(out)


def _object_solid(o: ObjectSpec, pose: Pose) -> Solid:
    role = "scale" if o.scale else "static" if o.is_static else "dynamic"
    if o.shape == "box":
        return Solid(f"object/{o.name}", "box", o.size_m, pose, role)
    d = 2.0 * o.radius_m
    if o.shape == "sphere":
        return Solid(f"object/{o.name}", "sphere", (d, d, d), pose, role)
    turned = Pose(pose.position_m, multiply(pose.orientation_xyzw, CYLINDER_TO_Y))
    return Solid(f"object/{o.name}", "cylinder", (d, d, o.length_m), turned, role)


def object_solids(spec: WorldSpec, objects: Sequence[m.ObjectState]) -> tuple[Solid, ...]:
    """Every object of the world spec: at its ground-truth pose when ``objects`` reports it
    (dynamic objects and scales), else at its spec position (static, unrotated)."""
    seen = {o.name: o for o in objects}
    out = []
    for o in spec.objects:
        t = seen.get(o.name)
        pose = (
            Pose(tuple(map(float, t.position_m)), tuple(map(float, t.orientation_xyzw)))
            if t is not None
            else Pose(tuple(map(float, o.position_m)))
        )
        out.append(_object_solid(o, pose))
    return tuple(out)
