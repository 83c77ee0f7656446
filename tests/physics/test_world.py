import math
import random

import numpy as np
import pybullet as p
import pytest

from qddhand.hand_model.gravity import gravity_torque_nm
from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import DEFAULT_PARAMS, load_params
from qddhand.hand_model.transmission import Differential
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.world_spec import WorldSpec
from qddhand.services.physics import bodies
from qddhand.services.physics.world import HandWorld

P = DEFAULT_PARAMS
DIFF = Differential.from_params(P)
KIN = [FingerKinematics.from_params(f) for f in P.fingers]
ZERO = ((0.0, 0.0), (0.0, 0.0))


def world(d=None, **kw):
    return HandWorld(P, WorldSpec.from_dict(d or {}), **kw)


def motor_torques(tau_theta_per_finger):
    return [tuple(DIFF.motor_torque_from_joint_torque(t)) for t in tau_theta_per_finger]


def hold_torques(w, g=9.81, tip_force=(None, None)):
    """Joint torques holding both fingers against gravity, plus J^T f for a fingertip force
    f (hand frame, the force the tip exerts on the environment) where given."""
    out = []
    for f, (theta, _) in enumerate(w.joint_state()):
        tau = np.array(gravity_torque_nm(P.fingers[f], theta, g))
        if tip_force[f] is not None:
            tau += KIN[f].jacobian(theta).T @ np.asarray(tip_force[f])
        out.append(tau)
    return motor_torques(out)


def test_fk_matches_hand_model():
    rng = random.Random(1)
    for _ in range(8):
        theta = [
            [rng.uniform(f.joint_lower_rad[j], f.joint_upper_rad[j]) for j in range(2)]
            for f in P.fingers
        ]
        wrist = [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.1, 0.3)]
        d = {"initial_joint_rad": theta, "wrist": {"keyframes": [[0.0, *wrist]]}}
        with world(d) as w:
            t = w.truth()
            tips = p.getLinkStates(w._hand, list(bodies.tip_links(2)), physicsClientId=w._client)
            for f in range(2):
                fk = KIN[f].fk(theta[f])
                assert t.fingertip_m[f] == pytest.approx(tuple(fk), abs=1e-6)
                world_tip = np.array(tips[f][0])
                expected = np.add(wrist, (fk[0], 0.0, fk[1]))
                np.testing.assert_allclose(world_tip, expected, atol=1e-6)
                assert t.joint_angle_rad[f] == pytest.approx(tuple(theta[f]), abs=1e-12)


def test_rotor_state_consistent_with_differential():
    with world({"initial_joint_rad": [[0.3, 0.7], [-0.2, 1.1]]}) as w:
        for _ in range(50):
            w.step(ZERO, w.tick * w.dt_s)
        for (theta, dtheta), (q, dq) in zip(w.joint_state(), w.rotor_state(), strict=True):
            np.testing.assert_allclose(q, DIFF.motor_from_joint(theta), atol=1e-12)
            np.testing.assert_allclose(dq, DIFF.motor_from_joint(dtheta), atol=1e-12)
            np.testing.assert_allclose(DIFF.joint_from_motor(q), theta, atol=1e-12)
        assert any(abs(v) > 1e-3 for _, dq in w.rotor_state() for v in dq)  # it moved


def joint_impedance(w, theta_d, k=0.5, b=0.01):
    taus = []
    for f, (theta, dtheta) in enumerate(w.joint_state()):
        g = gravity_torque_nm(P.fingers[f], theta, w.spec.gravity_m_s2)
        taus.append([k * (theta_d[j] - theta[j]) - b * dtheta[j] + g[j] for j in range(2)])
    return motor_torques(taus)


def test_deterministic():
    d = {
        "initial_joint_rad": [[-0.3, 0.3], [-0.3, 0.3]],
        "objects": [
            {"name": "table", "shape": "box", "size_m": [0.4, 0.2, 0.02], "position_m": [0, 0, 0]},
            {
                "name": "ball",
                "shape": "sphere",
                "radius_m": 0.025,
                "position_m": [0.0, 0.0, 0.036],
                "mass_kg": 0.05,
            },
        ],
        "wrist": {"keyframes": [[0.0, 0.0, 0.0, 0.2], [0.2, 0.0, 0.0, 0.14]]},
    }
    touched = 0.0
    with world(d) as a, world(d) as b:
        for i in range(500):
            t = i * 1e-3
            close = min(max(t - 0.2, 0.0) / 0.2, 1.0)  # after the descent, close the fingers
            theta_d = (-0.3 + 0.6 * close, 0.3 + 0.01 * math.sin(40 * t))
            a.step(joint_impedance(a, theta_d), t)
            b.step(joint_impedance(b, theta_d), t)
            if i == 300:
                a.apply_external_wrench("ball", (0.5, 0.0, 0.0), (0.0, 0.01, 0.0))
                b.apply_external_wrench("ball", (0.5, 0.0, 0.0), (0.0, 0.01, 0.0))
            ta = a.truth()
            assert ta == b.truth()
            assert a.rotor_state() == b.rotor_state()
            touched = max(touched, *ta.finger_contact_force_n)
        assert touched > 0.05  # the test exercised finger contacts
        assert a.truth().objects[0].contact_force_n > 0.0  # the ball is squeezed


def test_backdrivable_under_gravity_and_held_by_torque():
    theta0 = ((0.6, 0.0), (-0.5, 0.3))  # tips apart: the fingers collide with each other
    d = {"initial_joint_rad": theta0}
    with world(d) as free, world(d) as held:
        for i in range(500):
            free.step(ZERO, i * 1e-3)
            held.step(hold_torques(held), i * 1e-3)
        assert free.joint_state()[0][0][0] < 0.6 - 0.1  # swung down
        assert free.joint_state()[1][0][0] > -0.5 + 0.1
        for f in range(2):
            assert held.joint_state()[f][0] == pytest.approx(theta0[f], abs=2e-3)


def test_hand_turned_palm_vertical_is_held_still_by_the_rotated_compensation():
    """World gravity along -X (coin pick): the hand-frame model with down_hand (-1, 0) holds
    both fingers still in PyBullet; the default (-Y) model lets them fall."""
    start = [[-0.5, 1.3], [-0.47, 1.25]]
    d = {"gravity_dir": [-1.0, 0.0, 0.0], "initial_joint_rad": start}
    moved = {}
    for down in [(-1.0, 0.0), (0.0, -1.0)]:
        with world(d) as w:
            for _ in range(200):
                taus = motor_torques(
                    [
                        gravity_torque_nm(P.fingers[f], th, down_hand=down)
                        for f, (th, _) in enumerate(w.joint_state())
                    ]
                )
                w.step(taus, w.tick * w.dt_s)
            moved[down] = max(
                abs(th[j] - start[f][j])
                for f, (th, _) in enumerate(w.joint_state())
                for j in (0, 1)
            )
    assert moved[(-1.0, 0.0)] < 2e-3  # drive-train friction free: only integration drift
    assert moved[(0.0, -1.0)] > 0.05


@pytest.mark.parametrize("force_n", [1.0, 3.0, 6.0])
def test_fingertip_force_reads_on_scale(force_n):
    theta0 = P.press_reference_joint_rad
    tip = KIN[0].fk(theta0)
    wrist_z = 0.2
    top_z = wrist_z + tip[1] - bodies.TIP_RADIUS_M - 0.0005  # 0.5 mm below the tip sphere
    d = {
        "initial_joint_rad": [list(theta0), [-0.3, 0.0]],
        "objects": [
            {
                "name": "scale",
                "shape": "box",
                "size_m": [0.04, 0.06, 0.02],
                "position_m": [tip[0], 0.0, top_z - 0.01],
                "scale": True,
            }
        ],
        "wrist": {"keyframes": [[0.0, 0.0, 0.0, wrist_z]]},
    }
    with world(d) as w:
        for i in range(1000):
            w.step(hold_torques(w, tip_force=((0.0, -force_n), None)), i * 1e-3)
        t = w.truth()
        assert t.scale_force_n == pytest.approx(force_n, rel=0.03)
        assert t.finger_contact_force_n[0] == pytest.approx(force_n, rel=0.03)
        assert t.finger_contact_force_n[1] == 0.0
        assert t.objects[0].name == "scale"
        assert t.objects[0].contact_force_n == pytest.approx(force_n, rel=0.03)


def test_wrist_trajectory_followed():
    keys = [
        [0.0, 0.0, 0.0, 0.25],
        [0.1, 0.0, 0.0, 0.20],  # 0.5 m/s down
        [0.2, 0.05, 0.0, 0.20],
        [0.3, 0.05, 0.02, 0.25],
    ]
    d = {"wrist": {"keyframes": keys}, "initial_joint_rad": [[0.3, 0.6], [0.3, 0.6]]}
    with world(d) as w:
        spec = w.spec
        for i in range(400):
            w.step(hold_torques(w), i * 1e-3)
            target = spec.wrist.position_at((i + 1) * 1e-3)
            err = max(abs(a - b) for a, b in zip(w.truth().wrist_position_m, target, strict=True))
            assert err < 1e-3
        # the fingers ride along: tips stay near their hand-frame positions
        for f in range(2):
            assert w.truth().fingertip_m[f] == pytest.approx(tuple(KIN[f].fk((0.3, 0.6))), abs=3e-3)


def test_ball_rests_on_table():
    d = {
        "objects": [
            {"name": "table", "shape": "box", "size_m": [0.4, 0.3, 0.02], "position_m": [0, 0, 0]},
            {
                "name": "ball",
                "shape": "sphere",
                "radius_m": 0.03,
                "position_m": [0.1, 0.0, 0.04],
                "mass_kg": 0.05,
            },
        ]
    }
    with world(d) as w:
        for i in range(2000):
            w.step(ZERO, i * 1e-3)
        (ball,) = w.truth().objects
        assert ball.name == "ball"
        assert np.linalg.norm(np.subtract(ball.position_m, (0.1, 0.0, 0.04))) < 1e-4
        assert ball.contact_force_n == 0.0  # the table is not the hand


def test_planar_object_stays_in_plane():
    d = {
        "objects": [
            {
                "name": "block",
                "shape": "box",
                "size_m": [0.03, 0.03, 0.03],
                "position_m": [0.1, 0.0, 0.05],
                "mass_kg": 0.05,
                "planar": True,
            },
            {
                "name": "can",
                "shape": "cylinder",
                "radius_m": 0.02,
                "length_m": 0.04,
                "position_m": [-0.1, 0.0, 0.05],
                "mass_kg": 0.05,
                "planar": True,
            },
        ]
    }
    with world(d) as w:
        for i in range(600):
            if i % 50 == 0:
                for name in ("block", "can"):
                    w.apply_external_wrench(name, (0.3, 2.0, 0.5), (0.02, 0.01, -0.02))
            w.step(ZERO, i * 1e-3)
        objs = {o.name: o for o in w.truth().objects}
        for name, x0 in (("block", 0.1), ("can", -0.1)):
            o = objs[name]
            assert o.position_m[1] == 0.0
            qx, qy, qz, _ = o.orientation_xyzw
            assert abs(qx) < 1e-12 and abs(qz) < 1e-12  # rotation about Y only
            assert o.position_m[0] > x0 + 0.01  # the +X pushes moved it
            assert o.position_m[2] < 0.05 - 0.5  # it fell (no table)
            assert abs(qy) > 1e-3  # and the torque about Y turned it


def test_external_wrench_on_free_ball_applies_once():
    d = {
        "gravity_m_s2": 0.0,
        "objects": [
            {"name": "ball", "shape": "sphere", "radius_m": 0.02, "position_m": [0.3, 0, 0.1]},
        ],
    }
    d["objects"][0]["mass_kg"] = 0.1
    with world(d) as w:
        w.apply_external_wrench("ball", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        w.step(ZERO, 0.0)
        for i in range(1, 101):
            w.step(ZERO, i * 1e-3)
        # impulse 1 N * 1 ms on 0.1 kg: 0.01 m/s for ~0.1 s = 1 mm
        (ball,) = w.truth().objects
        assert ball.position_m[0] - 0.3 == pytest.approx(1.01e-3, rel=0.05)
        with pytest.raises(KeyError):
            w.apply_external_wrench("nope", (0, 0, 0), (0, 0, 0))


def test_initial_posture_outside_limits_rejected():
    with pytest.raises(ValueError, match=r"initial_joint_rad\[1\]\[0\]"):
        world({"initial_joint_rad": [[0.0, 0.5], [3.0, 0.5]]})


def test_worlds_are_independent_and_close():
    a = world()
    b = world({"gravity_m_s2": 0.0, "initial_joint_rad": [[0.6, 0.0], [-0.5, 0.3]]})
    c = world({"initial_joint_rad": [[0.6, 0.0], [-0.5, 0.3]]})
    for i in range(200):
        b.step(ZERO, i * 1e-3)
        c.step(ZERO, i * 1e-3)
    assert b.joint_state()[0][0] == pytest.approx((0.6, 0.0), abs=1e-9)  # no gravity in b
    assert c.joint_state()[0][0][0] < 0.59
    a.close()
    a.close()  # idempotent
    b.close()
    c.close()


THREE = load_params("three_finger")


def test_three_fingers_each_in_its_own_turned_plane():
    """Base on the 40 mm circle at 180, 300, 60 deg; joint axis horizontal, normal to the
    finger's plane; fingertips in plane coordinates = FK; closing moves each tip inward."""
    theta = [[-0.3, 0.3], [-0.2, 0.4], [-0.1, 0.5]]
    spec = WorldSpec.from_dict({"initial_joint_rad": theta}, n_fingers=3)
    with HandWorld(THREE, spec) as w:
        kw = {"physicsClientId": w._client}
        t = w.truth()
        wrist = np.array(t.wrist_position_m)
        assert len(t.fingertip_m) == len(t.joint_angle_rad) == len(w.rotor_state()) == 3
        for f, finger in enumerate(THREE.fingers):
            yaw = finger.yaw_rad
            info = p.getJointInfo(w._hand, 3 * f, **kw)
            joint = np.array(p.getLinkState(w._hand, 3 * f, **kw)[4]) - wrist
            assert np.allclose(joint, 0.04 * np.array([-np.cos(yaw), -np.sin(yaw), 0]), atol=1e-9)
            assert math.degrees(math.atan2(-joint[1], -joint[0])) % 360 == pytest.approx(
                120 * f, abs=1e-6
            )
            orn = p.getLinkState(w._hand, 3 * f, **kw)[5]
            axis = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3) @ info[13]
            assert np.allclose(axis, (math.sin(yaw), -math.cos(yaw), 0.0), atol=1e-6)
            fk = FingerKinematics.from_params(finger).fk(theta[f])
            assert t.fingertip_m[f] == pytest.approx(tuple(fk), abs=1e-9)
        x0 = [tip[0] for tip in t.fingertip_m]  # all < 0: on the finger's side of the centre
        close = motor_torques([(0.02, 0.0)] * 3)  # joint 1 torque: positive closes
        for _ in range(100):
            w.step(close, w.tick * w.dt_s)
        assert all(tip[0] > x + 0.005 for tip, x in zip(w.truth().fingertip_m, x0, strict=True))
        with pytest.raises(ValueError, match="2 torque rows for a hand of 3 fingers"):
            w.step(ZERO, 0.0)


def test_three_fingertips_grip_a_free_ball_and_report_each_contact():
    """A free (not planar) ball at the centre, squeezed by the three tips: every finger
    reports its normal force, the ball the hand's, and it stays centred in X-Y."""
    spec = WorldSpec.from_dict(
        {
            "gravity_m_s2": 0.0,
            "initial_joint_rad": [[-0.25, 0.6]] * 3,
            "objects": [
                {
                    "name": "ball",
                    "shape": "sphere",
                    "radius_m": 0.02,
                    "position_m": [0.0, 0.0, 0.25 - 0.085],
                    "mass_kg": 0.03,
                    "friction": 1.0,
                }
            ],
        },
        n_fingers=3,
    )
    with HandWorld(THREE, spec) as w:
        for _ in range(300):
            w.step(motor_torques([(0.03, 0.0)] * 3), w.tick * w.dt_s)
        t = w.truth()
        assert all(f > 0.2 for f in t.finger_contact_force_n), t.finger_contact_force_n
        assert t.objects[0].contact_force_n == pytest.approx(sum(t.finger_contact_force_n))
        assert np.hypot(*t.objects[0].position_m[:2]) < 1e-3


def test_world_spec_sized_by_the_hand():
    with pytest.raises(ScenarioError, match=r"world\.initial_joint_rad has 2 pairs for a hand"):
        HandWorld(THREE, WorldSpec.from_dict({}))
    with pytest.raises(ScenarioError, match=r"initial_joint_rad must be an array of 3"):
        WorldSpec.from_dict({"initial_joint_rad": [[0.0, 0.5]] * 2}, n_fingers=3)
    assert WorldSpec.from_dict({}, n_fingers=3).initial_joint_rad == ((0.0, 0.5),) * 3
