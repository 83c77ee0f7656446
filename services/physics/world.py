"""The PyBullet world of the physics process: the hand (palm + its planar 2R fingers, as
many as its parameters hold, each in its own plane turned by yaw_rad), the scenario's
objects and the wrist motion. Pure: no clock, no I/O; time is `tick`. Every per-finger
reading is a row per finger; fingertips are in each finger's own plane coordinates.

Boundary (docs/design.md §1): electromagnetic rotor torques in, rotor angles/velocities
out, once per tick. The rotors are not separate bodies: their inertia is reflected into
the joints (see bodies.link_inertia_diagonals) and the differential maps torques and
angles (hand_model.transmission.Differential).

Dynamics choices (all explicit, docs/design.md §9):

* every finger joint's default velocity motor is disabled (force 0) and PyBullet's own
  joint damping, link linear/angular damping are 0; the drive-train losses are applied
  here as a joint torque  -JOINT_VISCOUS * v - JOINT_COULOMB * tanh(v / COULOMB_V0), from
  the joint velocity at the start of the step (explicit; stable because
  JOINT_VISCOUS * dt / I < 1e-3 with the reflected rotor inertia, about 4e-4 kg m^2).
  Values: viscous 2e-4 Nm s/rad (belt + bevel train), Coulomb 2e-3 Nm smoothed over
  0.05 rad/s. A QDD train is highly backdrivable,
  so both are small: 2e-3 Nm is about 3 % of the joint-1 torque a 2 N fingertip force
  needs at the press posture (0, 0.8), and it vanishes at rest (no stiction model), so at
  steady state the motor torque maps exactly to fingertip force (test: scale within 1e-7).
* joint limits from FingerParams (PyBullet joint-limit constraints).
* one solver step of dt per stepSimulation (numSubSteps 0), NUM_SOLVER_ITERATIONS PGS
  iterations, deterministic overlapping pairs; contacts are rigid (LCP with ERP
  CONTACT_ERP, no spring-damper contact model): stiff contacts make the scale reading the
  statics answer J^-T tau; collision margins are PyBullet's per-shape defaults.
* the palm is pinned to the wrist trajectory by a JOINT_FIXED constraint to the world whose
  pivot is moved each step to the wrist position at the end of the step; with constraint
  erp 1 the solver gives the palm exactly the velocity (target - position) / dt during the
  step (no lag: measured < 1e-9 m error at 0.5 m/s), so contacts see a moving hand. The
  palm is an infinitely stiff arm up to WRIST_MAX_FORCE_N.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import pybullet as p

from qddhand.hand_model.maths import Vec3
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.transmission import Differential
from qddhand.scenarios.world_spec import WorldSpec
from qddhand.services.physics import bodies

JOINT_VISCOUS_NMS_PER_RAD = 2e-4
JOINT_COULOMB_NM = 2e-3
COULOMB_V0_RAD_S = 0.05
NUM_SOLVER_ITERATIONS = 50
CONTACT_ERP = 0.2
# non-contact constraints (the wrist pin, joint limits): correct the whole position error in
# one step. PyBullet 3.2.7 ignores changeConstraint(erp=...) for multibody constraints and
# the default 0.2 lets the palm lag 4 v dt behind the wrist trajectory (2 mm at 0.5 m/s).
CONSTRAINT_ERP = 1.0
WRIST_MAX_FORCE_N = 1e5


@dataclass(frozen=True)
class ObjectTruth:
    name: str
    position_m: Vec3  # world, centre of mass
    orientation_xyzw: tuple[float, float, float, float]  # world
    contact_force_n: float  # sum of normal forces from the hand (fingers and palm) on it


@dataclass(frozen=True)
class WorldTruth:
    """Ground truth after the last step; plain floats and tuples only."""

    tick: int
    wrist_position_m: Vec3  # palm-surface centre, world frame (simulated, not commanded)
    # tip centres relative to the wrist, each in its finger's plane (x, y), per finger
    fingertip_m: tuple[tuple[float, float], ...]
    joint_angle_rad: tuple[tuple[float, float], ...]  # per finger
    scale_force_n: float  # sum of normal forces on the scale object(s); 0 if none
    finger_contact_force_n: tuple[float, ...]  # normal forces on each finger's links
    objects: tuple[ObjectTruth, ...]  # dynamic objects and scales, in spec order


class HandWorld:
    """One simulated world. Several can coexist (each owns a DIRECT PyBullet client)."""

    def __init__(self, params: HandParams, spec: WorldSpec, dt_s: float = 1e-3) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be > 0 (got {dt_s})")
        spec.check_joint_limits(params)
        self.params = params
        self.spec = spec
        self.dt_s = float(dt_s)
        self.tick = 0
        self.n_fingers = params.n_fingers
        self._diff = Differential.from_params(params)
        # plain-float copies of the differential, for the per-tick path
        mt = self._diff.joint_torque_from_motor_torque
        c0, c1 = mt((1.0, 0.0)), mt((0.0, 1.0))
        self._tq = (float(c0[0]), float(c1[0]), float(c0[1]), float(c1[1]))  # D^-T row-major
        mj = self._diff.motor_from_joint
        c0, c1 = mj((1.0, 0.0)), mj((0.0, 1.0))
        self._qj = (float(c0[0]), float(c1[0]), float(c0[1]), float(c1[1]))  # D^-1 row-major

        self._client = cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("cannot connect to PyBullet (DIRECT)")
        self._kw = kw = {"physicsClientId": cid}
        try:
            self._build(kw)
        except BaseException:
            p.disconnect(**kw)
            raise

    def _build(self, kw: dict[str, int]) -> None:
        spec, params = self.spec, self.params
        p.resetSimulation(**kw)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt_s,
            numSubSteps=0,
            numSolverIterations=NUM_SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            erp=CONSTRAINT_ERP,
            contactERP=CONTACT_ERP,
            frictionERP=CONTACT_ERP,
            enableConeFriction=1,
            enableFileCaching=0,
            **kw,
        )
        p.setGravity(*(spec.gravity_m_s2 * g for g in spec.gravity_dir), **kw)

        w0 = spec.wrist.position_at(0.0)
        refl = self._diff.reflected_rotor_inertia_kgm2(params.motor.rotor_inertia_kgm2)
        self._hand = hand = bodies.create_hand(self._client, params, w0, refl)
        p.changeDynamics(hand, -1, linearDamping=0.0, angularDamping=0.0, **kw)
        for f, finger in enumerate(params.fingers):
            for j in range(2):
                link = bodies.LINKS_PER_FINGER * f + j
                p.setJointMotorControl2(hand, link, p.VELOCITY_CONTROL, force=0.0, **kw)
                p.changeDynamics(
                    hand,
                    link,
                    jointDamping=0.0,
                    jointLowerLimit=finger.joint_lower_rad[j],
                    jointUpperLimit=finger.joint_upper_rad[j],
                    **kw,
                )
                p.resetJointState(hand, link, spec.initial_joint_rad[f][j], 0.0, **kw)
        self._wrist_c = p.createConstraint(
            hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], list(w0), **kw
        )
        p.changeConstraint(self._wrist_c, list(w0), maxForce=WRIST_MAX_FORCE_N, **kw)

        self._objects = [bodies.create_object(self._client, o) for o in spec.objects]
        self._by_name = {b.spec.name: b for b in self._objects}
        self._reported = [b for b in self._objects if b.spec.reported]
        self._scales = [b.body for b in self._objects if b.spec.scale]
        n = self.n_fingers
        self._finger_of_link = bodies.finger_of_link(n)
        self._joints = list(bodies.revolute_joints(n))
        self._tips = list(bodies.tip_links(n))
        self._pending: list[tuple[int, int, Sequence[float], Sequence[float]]] = []
        self._read_joints()

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        if self._client is not None:
            p.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self) -> HandWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # ------------------------------------------------------------------ stepping

    def _read_joints(self) -> None:
        s = p.getJointStates(self._hand, self._joints, **self._kw)
        self._pos = tuple(j[0] for j in s)  # theta1, theta2 of finger 0, then finger 1, ...
        self._vel = tuple(j[1] for j in s)

    def wrist_target_m(self, t_s: float) -> Vec3:
        """Commanded wrist position at time t_s (world frame)."""
        return self.spec.wrist.position_at(t_s)

    def step(self, motor_torques_nm: Sequence[Sequence[float]], t_s: float) -> None:
        """Advance one dt: apply the rotors' electromagnetic torques (a row (tau_q1, tau_q2)
        per finger, Nm) through the differential plus drive-train friction, move the
        wrist to its position at t_s + dt, step."""
        if len(motor_torques_nm) != self.n_fingers:
            raise ValueError(
                f"{len(motor_torques_nm)} torque rows for a hand of {self.n_fingers} fingers"
            )
        a, b, c, d = self._tq
        v = self._vel
        bv, tc, v0 = JOINT_VISCOUS_NMS_PER_RAD, JOINT_COULOMB_NM, COULOMB_V0_RAD_S
        tanh = math.tanh
        forces = []
        for f, (u1, u2) in enumerate(motor_torques_nm):
            v1, v2 = v[2 * f], v[2 * f + 1]
            forces += [
                a * u1 + b * u2 - bv * v1 - tc * tanh(v1 / v0),
                c * u1 + d * u2 - bv * v2 - tc * tanh(v2 / v0),
            ]
        kw = self._kw
        p.setJointMotorControlArray(self._hand, self._joints, p.TORQUE_CONTROL, forces=forces, **kw)
        p.changeConstraint(
            self._wrist_c,
            self.spec.wrist.position_at(t_s + self.dt_s),
            maxForce=WRIST_MAX_FORCE_N,
            **kw,
        )
        t_next = t_s + self.dt_s
        for dist in self.spec.disturbances:
            if dist.active(t_next - 0.5 * self.dt_s):
                self.apply_external_wrench(dist.object, dist.force_n, dist.torque_nm)
        if self._pending:
            for body, link, force, torque in self._pending:
                pos = (
                    p.getBasePositionAndOrientation(body, **kw)[0]
                    if link < 0
                    else p.getLinkState(body, link, computeForwardKinematics=1, **kw)[0]
                )
                p.applyExternalForce(body, link, force, pos, p.WORLD_FRAME, **kw)
                p.applyExternalTorque(body, link, torque, p.WORLD_FRAME, **kw)
            self._pending.clear()
        p.stepSimulation(**kw)
        self.tick += 1
        self._read_joints()

    def apply_external_wrench(
        self, object_name: str, force_n: Sequence[float], torque_nm: Sequence[float]
    ) -> None:
        """Apply a world-frame force (at the centre of mass) and torque to a dynamic object
        during the next step only."""
        obj = self._by_name.get(object_name)
        if obj is None:
            raise KeyError(f"no object named {object_name!r}")
        if obj.spec.is_static:
            raise ValueError(f"object {object_name!r} is static")
        force = [float(x) for x in force_n]
        torque = [float(x) for x in torque_nm]
        if len(force) != 3 or len(torque) != 3:
            raise ValueError("force_n and torque_nm must have 3 components")
        self._pending.append((obj.body, obj.link, force, torque))

    # ------------------------------------------------------------------ readings

    def joint_state(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Per finger ((theta1, theta2) rad, (theta1dot, theta2dot) rad/s)."""
        q, v = self._pos, self._vel
        return [((q[2 * f], q[2 * f + 1]), (v[2 * f], v[2 * f + 1])) for f in range(self.n_fingers)]

    def rotor_state(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Per finger ((q1, q2) rad, (q1dot, q2dot) rad/s) = D^-1 (theta, thetadot): the
        rotor angles the motor encoders see (zero at joint zero)."""
        a, b, c, d = self._qj
        return [
            ((a * q1 + b * q2, c * q1 + d * q2), (a * v1 + b * v2, c * v1 + d * v2))
            for (q1, q2), (v1, v2) in self.joint_state()
        ]

    def truth(self) -> WorldTruth:
        kw = self._kw
        hand = self._hand
        wrist = p.getBasePositionAndOrientation(hand, **kw)[0]
        tips = p.getLinkStates(hand, self._tips, computeForwardKinematics=1, **kw)
        wx, wy, wz = wrist
        fingertip = tuple(
            finger.in_plane((tip[0][0] - wx, tip[0][1] - wy, tip[0][2] - wz))
            for tip, finger in zip(tips, self.params.fingers, strict=True)
        )
        finger_force = [0.0] * self.n_fingers
        on_object: dict[int, float] = {}
        fol = self._finger_of_link
        for c in p.getContactPoints(bodyA=hand, **kw):
            fn = c[9]
            if c[1] == hand:
                own, other_body, other_link = c[3], c[2], c[4]
            else:
                own, other_body, other_link = c[4], c[1], c[3]
            f = fol[own + 1]
            if f >= 0:
                finger_force[f] += fn
            if other_body == hand:  # finger against finger
                g = fol[other_link + 1]
                if g >= 0 and g != f:
                    finger_force[g] += fn
            else:
                on_object[other_body] = on_object.get(other_body, 0.0) + fn
        scale = 0.0
        for body in self._scales:
            for c in p.getContactPoints(bodyA=body, **kw):
                scale += c[9]
        objects = []
        for obj in self._reported:
            if obj.link < 0:
                pos, orn = p.getBasePositionAndOrientation(obj.body, **kw)
            else:
                ls = p.getLinkState(obj.body, obj.link, computeForwardKinematics=1, **kw)
                pos, orn = ls[0], ls[1]
            objects.append(
                ObjectTruth(
                    name=obj.spec.name,
                    position_m=pos,
                    orientation_xyzw=orn,
                    contact_force_n=on_object.get(obj.body, 0.0),
                )
            )
        q = self._pos
        return WorldTruth(
            tick=self.tick,
            wrist_position_m=wrist,
            fingertip_m=fingertip,
            joint_angle_rad=tuple((q[2 * f], q[2 * f + 1]) for f in range(self.n_fingers)),
            scale_force_n=scale,
            finger_contact_force_n=tuple(finger_force),
            objects=tuple(objects),
        )
