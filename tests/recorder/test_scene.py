"""recorder.scene against the bodies physics builds: every solid's pose and bounding box
equal PyBullet's, for a hand with bent fingers and a cylinder on a post."""

from __future__ import annotations

import itertools

import numpy as np
import pybullet as p
import pytest

from qddhand.hand_model.kinematics import FingerKinematics
from qddhand.hand_model.params import load_params
from qddhand.recorder import scene
from qddhand.scenarios.loader import load_scenario
from qddhand.scenarios.world_spec import WorldSpec
from qddhand.services.physics.world import HandWorld


def matrix(q):
    return np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)


def aabb(s: scene.Solid):
    """World bounding box of a solid: of its sphere, else of its box's corners (PyBullet's)."""
    c = np.array(s.pose.position_m)
    half = np.array(s.size_m) / 2
    if s.shape == "sphere":
        return c - half, c + half
    corners = np.array(list(itertools.product(*[(-h, h) for h in half])))
    world = corners @ matrix(s.pose.orientation_xyzw).T + c
    return world.min(axis=0), world.max(axis=0)


def assert_finger_is_the_pybullet_links(w: HandWorld, solids: dict, f: int, atol_m: float):
    """Finger ``f``'s link1, link2 and tip solids: pose (within ``atol_m``) and bounding box
    (1e-6) equal PyBullet's links of that finger."""
    kw = {"physicsClientId": w._client}
    for j, part in enumerate(("link1", "link2", "tip")):
        pos, orn = p.getLinkState(w._hand, 3 * f + j, computeForwardKinematics=1, **kw)[:2]
        s = solids[f"finger{f}/{part}"]
        assert np.allclose(s.pose.position_m, pos, atol=atol_m), s.id
        assert np.allclose(matrix(s.pose.orientation_xyzw), matrix(orn), atol=atol_m), s.id
        lo, hi = p.getAABB(w._hand, 3 * f + j, **kw)
        assert np.allclose(aabb(s), (lo, hi), atol=1e-6), s.id


@pytest.fixture(scope="module")
def world():
    params = load_params(None)
    spec = WorldSpec.from_dict(load_scenario("form_closure_cyl30").world)
    with HandWorld(params, spec) as w:
        for k in range(100):  # bend the fingers; let the cylinder settle
            w.step(((0.04, -0.03), (0.02, 0.03)), k * w.dt_s)
        yield params, spec, w


def test_hand_solids_are_the_pybullet_links(world):
    params, _, w = world
    t = w.truth()
    frames = scene.hand_frames(params, t.wrist_position_m, t.joint_angle_rad)
    solids = {s.id: s for s in scene.hand_solids(params, frames)}
    kw = {"physicsClientId": w._client}
    assert set(solids) == {"palm"} | {
        f"finger{f}/{part}" for f in range(2) for part in ("link1", "link2", "tip")
    }
    for f in range(2):
        assert abs(t.joint_angle_rad[f][0]) > 0.1 and abs(t.joint_angle_rad[f][1]) > 0.01  # bent
        tip = np.add(t.wrist_position_m, (t.fingertip_m[f][0], 0.0, t.fingertip_m[f][1]))
        fk = FingerKinematics.from_params(params.fingers[f]).fk(t.joint_angle_rad[f])
        assert np.allclose(solids[f"finger{f}/tip"].pose.position_m, tip, atol=1e-9)
        assert np.allclose(np.array(t.wrist_position_m)[[0, 2]] + fk, tip[[0, 2]], atol=1e-9)
        # 1e-6: scene's palm is unrotated, PyBullet's pinned palm turns by ~4e-7 rad
        assert_finger_is_the_pybullet_links(w, solids, f, atol_m=1e-6)
    assert np.allclose(aabb(solids["palm"]), p.getAABB(w._hand, -1, **kw), atol=1e-6)


def test_object_solids_are_the_pybullet_objects(world):
    _, spec, w = world
    t = w.truth()
    assert [o.name for o in t.objects] == ["cylinder"]  # the post is static: not reported
    solids = {s.id: s for s in scene.object_solids(spec, t.objects)}
    assert set(solids) == {"object/post", "object/cylinder"}
    assert solids["object/post"].role == "static" and solids["object/cylinder"].role == "dynamic"
    cyl = solids["object/cylinder"]
    axis = matrix(cyl.pose.orientation_xyzw) @ [0, 0, 1]
    assert np.allclose(axis, matrix(t.objects[0].orientation_xyzw) @ [0, 1, 0], atol=1e-12)
    kw = {"physicsClientId": w._client}
    for built in w._objects:
        lo, hi = p.getAABB(built.body, built.link, **kw)
        assert np.allclose(aabb(solids[f"object/{built.spec.name}"]), (lo, hi), atol=1e-6)


def test_compose_and_rotate_are_the_rotation_matrices():
    a = scene.Pose(
        (0.1, -0.2, 0.3),
        tuple(np.array([0.1, 0.7, -0.3, 0.6]) / np.linalg.norm([0.1, 0.7, -0.3, 0.6])),
    )
    b = scene.Pose((0.05, 0.0, -0.02), (0.0, np.sin(0.4), 0.0, np.cos(0.4)))
    c = scene.compose(a, b)
    ra, rb = matrix(a.orientation_xyzw), matrix(b.orientation_xyzw)
    assert np.allclose(c.position_m, np.array(a.position_m) + ra @ b.position_m)
    assert np.allclose(matrix(c.orientation_xyzw), ra @ rb)
    assert np.allclose(scene.rotate(a.orientation_xyzw, (1.0, 2.0, 3.0)), ra @ [1, 2, 3])


def test_three_finger_hand_scene_is_the_pybullet_hand():
    """The fingers' planes turned by 0, 120 and 240 deg: every link and tip where PyBullet
    has it, and each tip's plane coordinates (ground truth) its own finger's FK."""
    params = load_params("three_finger")
    theta = [[0.3, 0.6], [-0.2, 1.0], [0.5, 0.2]]
    spec = WorldSpec.from_dict({"initial_joint_rad": theta}, n_fingers=3)
    with HandWorld(params, spec) as w:
        t = w.truth()
        frames = scene.hand_frames(params, t.wrist_position_m, t.joint_angle_rad)
        solids = {s.id: s for s in scene.hand_solids(params, frames)}
        assert len(solids) == 1 + 3 * 3
        for f, finger in enumerate(params.fingers):
            fk = FingerKinematics.from_params(finger).fk(theta[f])
            assert np.allclose(t.fingertip_m[f], fk, atol=1e-9)
            c, s_ = np.cos(finger.yaw_rad), np.sin(finger.yaw_rad)
            tip = np.add(t.wrist_position_m, (c * fk[0], s_ * fk[0], fk[1]))
            assert np.allclose(solids[f"finger{f}/tip"].pose.position_m, tip, atol=1e-9)
            assert_finger_is_the_pybullet_links(w, solids, f, atol_m=1e-9)
