"""Construction of the PyBullet bodies: the hand (palm + its planar 2R fingers, 1 to
MAX_FINGERS, as one multibody) and the scenario objects. No files on disk, no URDF.

Geometry (world: Z up; a finger's plane is world X-Z turned about world Z by its yaw_rad;
hand X = world X for yaw 0, hand Y = world Z):

* palm: box ``base_size_m`` (133 x 120 mm, X x Y) and PALM_THICKNESS_M thick, sitting on top
  of the hand-frame origin (the palm surface is the plane through the wrist point). The
  base's link frame and inertial frame coincide with the wrist point (palm surface centre)
  so that getBasePositionAndOrientation() returns the wrist directly; the palm is driven
  kinematically, so where its centre of mass sits does not change the finger dynamics.
* finger i: link 1 frame at joint 1 = wrist + FingerParams.in_palm(base_xy_m), turned
  about world Z by yaw_rad (identity for yaw 0), so the whole chain below lies in the
  finger's plane and every local coordinate is the yaw-0 one; link 2 frame at joint 2,
  L1 below link 1 along the link; a fixed "tip" link whose frame is the centre of the
  fingertip sphere, L2 below joint 2 along link 2. So FingerKinematics' link-2 length ends
  at the tip sphere's centre: FK(theta) is the sphere centre, and the contact point with a
  flat surface is TIP_RADIUS_M further along the surface normal.
* joint axes: (0, -side, 0) in the link frames (world Y turned by yaw). A rotation by +theta
  about (0, -side, 0) turns "straight down" into (side sin theta, 0, -cos theta), exactly
  the hand model's convention, so PyBullet joint angles equal hand_model's theta.
* links are boxes LINK_THICKNESS_M (in plane) x LINK_WIDTH_M (across it) x link length; their
  centres of mass at mid-length; the tip sphere is its own light fixed link.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import pybullet as p

from qddhand.hand_model.maths import yaw_quaternion
from qddhand.hand_model.params import FingerParams, HandParams
from qddhand.hand_model.solids import LINK_THICKNESS_M, LINK_WIDTH_M, PALM_THICKNESS_M, TIP_RADIUS_M
from qddhand.scenarios.world_spec import ObjectSpec

PALM_MASS_KG = 1.25  # the paper's hand weight; the palm is kinematic anyway
# palm, links and fingertips (silicone-covered tips): PyBullet's default lateral friction,
# set explicitly; the friction coefficient of a contact is the product of both bodies' values
HAND_FRICTION = 0.5


# Link indices of the hand multibody: finger f has joint-1 link 3f, joint-2 link 3f + 1 and
# the fixed tip link 3f + 2. Link -1 is the palm.
LINKS_PER_FINGER = 3


def revolute_joints(n_fingers: int) -> tuple[int, ...]:
    """The joint-1 and joint-2 links of every finger, in finger order."""
    return tuple(LINKS_PER_FINGER * f + j for f in range(n_fingers) for j in (0, 1))


def tip_links(n_fingers: int) -> tuple[int, ...]:
    """The fingertip link of every finger."""
    return tuple(LINKS_PER_FINGER * f + 2 for f in range(n_fingers))


def finger_of_link(n_fingers: int) -> tuple[int, ...]:
    """The finger of hand link ``l`` at index ``l + 1`` (-1: the palm)."""
    return (-1, *(f for f in range(n_fingers) for _ in range(LINKS_PER_FINGER)))


_IDENTITY = (0.0, 0.0, 0.0, 1.0)
# rotates a PyBullet cylinder's local Z axis onto world Y
_CYL_TO_Y = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        m / 12.0 * (sy * sy + sz * sz),
        m / 12.0 * (sx * sx + sz * sz),
        m / 12.0 * (sx * sx + sy * sy),
    )


def link_inertia_diagonals(
    finger: FingerParams, reflected_kgm2: Sequence[float]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Principal inertias (about the link COM, link axes) of link 1 and link 2, with the
    reflected rotor inertia of joint 1 / joint 2 added about the joint axis (link Y).

    PyBullet has no joint armature; adding J_refl to a link's inertia about the axis
    parallel to its joint gives exactly +J_refl on that joint's diagonal of the mass matrix
    for link 1. For link 2, whose angular velocity is theta1dot + theta2dot, the same term
    also lands on M11 and on the coupling M12 (the true rotor inertia is diagonal in joint
    space), i.e. joint 1 sees 2 n1^2 (1 + n2^2) J instead of 2 n1^2 J, and the finger has a
    mode 2.4 times lighter than the hand's, which a delayed damping term can set swinging
    (docs/design.md §9: measured, and the geared flywheel that removes it)."""
    t, w = LINK_THICKNESS_M, LINK_WIDTH_M
    i1 = _box_inertia(finger.link_mass_kg, t, w, finger.link1_m)
    i2 = _box_inertia(finger.link_mass_kg, t, w, finger.link2_m)
    return (
        (i1[0], i1[1] + float(reflected_kgm2[0]), i1[2]),
        (i2[0], i2[1] + float(reflected_kgm2[1]), i2[2]),
    )


def create_hand(
    client: int,
    params: HandParams,
    wrist_m: Sequence[float],
    reflected_kgm2: Sequence[float],
) -> int:
    """The hand multibody (floating base; the caller pins it to the wrist trajectory)."""
    kw = {"physicsClientId": client}
    bx, by = params.base_size_m
    palm = p.createCollisionShape(
        p.GEOM_BOX,
        halfExtents=[bx / 2.0, by / 2.0, PALM_THICKNESS_M / 2.0],
        collisionFramePosition=[0.0, 0.0, PALM_THICKNESS_M / 2.0],
        **kw,
    )
    masses, shapes, positions, inertial_pos, parents, types, axes = [], [], [], [], [], [], []
    orientations = []
    for f, finger in enumerate(params.fingers):
        l1, l2 = finger.link1_m, finger.link2_m
        half = [LINK_THICKNESS_M / 2.0, LINK_WIDTH_M / 2.0]
        s1 = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=[*half, l1 / 2.0], collisionFramePosition=[0, 0, -l1 / 2], **kw
        )
        s2 = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=[*half, l2 / 2.0], collisionFramePosition=[0, 0, -l2 / 2], **kw
        )
        tip = p.createCollisionShape(p.GEOM_SPHERE, radius=TIP_RADIUS_M, **kw)
        axis = [0.0, -float(finger.side), 0.0]
        base = LINKS_PER_FINGER * f
        masses += [finger.link_mass_kg, finger.link_mass_kg, finger.tip_mass_kg]
        shapes += [s1, s2, tip]
        positions += [list(finger.in_palm(finger.base_xy_m)), [0, 0, -l1], [0, 0, -l2]]
        orientations += [yaw_quaternion(finger.yaw_rad), _IDENTITY, _IDENTITY]
        inertial_pos += [[0, 0, -l1 / 2.0], [0, 0, -l2 / 2.0], [0, 0, 0]]
        parents += [0, base + 1, base + 2]  # 1-based parent indices; 0 = the palm
        types += [p.JOINT_REVOLUTE, p.JOINT_REVOLUTE, p.JOINT_FIXED]
        axes += [axis, axis, [0.0, 0.0, 1.0]]
    n = len(masses)
    hand = p.createMultiBody(
        baseMass=PALM_MASS_KG,
        baseCollisionShapeIndex=palm,
        baseVisualShapeIndex=-1,
        basePosition=list(wrist_m),
        baseOrientation=_IDENTITY,
        linkMasses=masses,
        linkCollisionShapeIndices=shapes,
        linkVisualShapeIndices=[-1] * n,
        linkPositions=positions,
        linkOrientations=orientations,
        linkInertialFramePositions=inertial_pos,
        linkInertialFrameOrientations=[_IDENTITY] * n,
        linkParentIndices=parents,
        linkJointTypes=types,
        linkJointAxis=axes,
        # fingers collide with each other, never with their own chain or the palm
        flags=p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS,
        **kw,
    )
    for f, finger in enumerate(params.fingers):
        i1, i2 = link_inertia_diagonals(finger, reflected_kgm2)
        base = LINKS_PER_FINGER * f
        p.changeDynamics(hand, base, mass=finger.link_mass_kg, localInertiaDiagonal=i1, **kw)
        p.changeDynamics(hand, base + 1, mass=finger.link_mass_kg, localInertiaDiagonal=i2, **kw)
    for link in range(-1, n):  # palm and every link: set, not left to PyBullet's defaults
        p.changeDynamics(
            hand,
            link,
            lateralFriction=HAND_FRICTION,
            rollingFriction=0.0,
            spinningFriction=0.0,
            **kw,
        )
    return hand


@dataclass(frozen=True)
class BuiltObject:
    """Ids of one object in PyBullet. `link` is the link carrying its shape (-1: base)."""

    spec: ObjectSpec
    body: int
    link: int


def _object_shape(client: int, o: ObjectSpec) -> int:
    kw = {"physicsClientId": client}
    if o.shape == "box":
        return p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2.0 for s in o.size_m], **kw)
    if o.shape == "sphere":
        return p.createCollisionShape(p.GEOM_SPHERE, radius=o.radius_m, **kw)
    return p.createCollisionShape(
        p.GEOM_CYLINDER,
        radius=o.radius_m,
        height=o.length_m,
        collisionFrameOrientation=_CYL_TO_Y,
        **kw,
    )


def object_inertia(o: ObjectSpec) -> tuple[float, float, float]:
    """Exact principal inertias in the object's (world-aligned) frame, kg m^2."""
    m = o.mass_kg
    if o.shape == "box":
        return _box_inertia(m, *o.size_m)
    if o.shape == "sphere":
        i = 0.4 * m * o.radius_m**2
        return (i, i, i)
    r, length = o.radius_m, o.length_m
    side = m / 12.0 * (3.0 * r * r + length * length)
    return (side, 0.5 * m * r * r, side)


def create_object(client: int, o: ObjectSpec) -> BuiltObject:
    """Static objects and free objects are single rigid bodies; planar objects are a fixed
    multibody chain prismatic X -> prismatic Z -> revolute Y carrying the shape on its last
    link (exact reduced coordinates: no drift out of the plane)."""
    kw = {"physicsClientId": client}
    shape = _object_shape(client, o)
    if not o.planar:
        body = p.createMultiBody(
            baseMass=o.mass_kg,
            baseCollisionShapeIndex=shape,
            baseVisualShapeIndex=-1,
            basePosition=list(o.position_m),
            baseOrientation=_IDENTITY,
            useMaximalCoordinates=True,
            **kw,
        )
        link = -1
    else:
        body = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=list(o.position_m),
            baseOrientation=_IDENTITY,
            linkMasses=[0.0, 0.0, o.mass_kg],
            linkCollisionShapeIndices=[-1, -1, shape],
            linkVisualShapeIndices=[-1, -1, -1],
            linkPositions=[[0, 0, 0]] * 3,
            linkOrientations=[_IDENTITY] * 3,
            linkInertialFramePositions=[[0, 0, 0]] * 3,
            linkInertialFrameOrientations=[_IDENTITY] * 3,
            linkParentIndices=[0, 1, 2],
            linkJointTypes=[p.JOINT_PRISMATIC, p.JOINT_PRISMATIC, p.JOINT_REVOLUTE],
            linkJointAxis=[[1, 0, 0], [0, 0, 1], [0, 1, 0]],
            **kw,
        )
        link = 2
        for j in range(3):
            p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, force=0.0, **kw)
            p.changeDynamics(body, j, jointDamping=0.0, **kw)
        p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, **kw)
    if o.mass_kg > 0.0:
        # mass passed along: for maximal-coordinate bodies PyBullet 3.2.7 otherwise sets the
        # mass to 0 together with the inertia (NaN on the next step)
        p.changeDynamics(body, link, mass=o.mass_kg, localInertiaDiagonal=object_inertia(o), **kw)
        p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, **kw)
    p.changeDynamics(
        body,
        link,
        lateralFriction=o.friction,
        rollingFriction=o.rolling_friction,
        spinningFriction=o.spinning_friction,
        restitution=o.restitution,
        **kw,
    )
    return BuiltObject(spec=o, body=body, link=link)
