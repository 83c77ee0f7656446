import pytest

from qddhand.scenarios.world_spec import DEFAULT_WRIST_M, WorldSpec, WorldSpecError


def _ball(**kw):
    d = {"name": "ball", "shape": "sphere", "radius_m": 0.03, "position_m": [0, 0, 0.03]}
    d.update(kw)
    return d


def test_defaults():
    s = WorldSpec.from_dict({})
    assert s.gravity_m_s2 == 9.81
    assert s.initial_joint_rad == ((0.0, 0.5), (0.0, 0.5))
    assert s.objects == ()
    assert s.wrist.position_at(0.0) == DEFAULT_WRIST_M
    assert s.wrist.position_at(5.0) == DEFAULT_WRIST_M
    o = WorldSpec.from_dict({"objects": [_ball()]}).objects[0]
    assert (o.mass_kg, o.friction, o.restitution, o.scale, o.planar) == (
        0.0,
        0.8,
        0.0,
        False,
        False,
    )
    assert o.is_static and not o.reported


def test_full_example():
    s = WorldSpec.from_dict(
        {
            "gravity_m_s2": 9.81,
            "initial_joint_rad": [[0.0, 0.5], [0.1, 0.4]],
            "objects": [
                {
                    "name": "scale",
                    "shape": "box",
                    "size_m": [0.12, 0.06, 0.02],
                    "position_m": [0.0, 0.0, -0.1],
                    "scale": True,
                },
                {
                    "name": "can",
                    "shape": "cylinder",
                    "radius_m": 0.03,
                    "length_m": 0.06,
                    "position_m": [0, 0, 0.1],
                    "mass_kg": 0.1,
                    "planar": True,
                },
            ],
            "wrist": {"keyframes": [[0.0, 0.0, 0.0, 0.25], [1.0, 0.0, 0.0, 0.20]]},
        }
    )
    assert s.object("scale").reported and s.object("scale").size_m == (0.12, 0.06, 0.02)
    assert s.object("can").planar
    assert s.wrist.position_at(0.5) == pytest.approx((0.0, 0.0, 0.225))
    assert s.wrist.velocity_at(0.5) == pytest.approx((0.0, 0.0, -0.05))
    assert s.wrist.position_at(2.0) == (0.0, 0.0, 0.2)
    assert s.wrist.position_at(-1.0) == (0.0, 0.0, 0.25)


@pytest.mark.parametrize(
    ("d", "message"),
    [
        ({"objects": [_ball(), _ball(), _ball(radius_m=-0.01)]}, r"world\.objects\[1\]\.name"),
        (
            {"objects": [_ball(name="a"), _ball(name="b"), _ball(name="c", radius_m=-0.01)]},
            r"world\.objects\[2\]\.radius_m must be > 0",
        ),
        ({"objects": [_ball(name="Big")]}, r"world\.objects\[0\]\.name must match"),
        ({"objects": [_ball(shape="cone")]}, r"world\.objects\[0\]\.shape"),
        ({"objects": [_ball(radiu_m=1)]}, r"world\.objects\[0\]\.radiu_m is not a known key"),
        ({"objects": [_ball(size_m=[1, 1, 1])]}, r"world\.objects\[0\]\.size_m does not apply"),
        (
            {"objects": [{"name": "b", "shape": "box", "position_m": [0, 0, 0]}]},
            r"world\.objects\[0\]\.size_m is required",
        ),
        (
            {
                "objects": [
                    {"name": "b", "shape": "box", "size_m": [1, 0, 1], "position_m": [0] * 3}
                ]
            },
            r"world\.objects\[0\]\.size_m\[1\] must be > 0",
        ),
        ({"objects": [_ball(position_m=[0, 0])]}, r"world\.objects\[0\]\.position_m must be"),
        ({"objects": [_ball(mass_kg=-1)]}, r"world\.objects\[0\]\.mass_kg must be >= 0"),
        ({"objects": [_ball(friction="x")]}, r"world\.objects\[0\]\.friction must be a number"),
        ({"objects": [_ball(restitution=1.5)]}, r"world\.objects\[0\]\.restitution must be <= 1"),
        ({"objects": [_ball(scale=1)]}, r"world\.objects\[0\]\.scale must be true or false"),
        ({"objects": [_ball(planar=True)]}, r"world\.objects\[0\]\.planar needs mass_kg > 0"),
        ({"objects": [{"name": "b"}]}, r"world\.objects\[0\]\.shape is required"),
        ({"gravity_m_s2": float("nan")}, r"world\.gravity_m_s2 must be finite"),
        ({"gravity": 9.81}, r"world\.gravity is not a known key"),
        ({"initial_joint_rad": [[0, 0.5]]}, r"world\.initial_joint_rad must be"),
        ({"initial_joint_rad": [[0, 0.5], [0, True]]}, r"world\.initial_joint_rad\[1\]\[1\]"),
        ({"wrist": {"keyframes": []}}, r"world\.wrist\.keyframes must be a non-empty"),
        ({"wrist": {"keyframes": [[0, 0, 0]]}}, r"world\.wrist\.keyframes\[0\] must be"),
        (
            {"wrist": {"keyframes": [[0, 0, 0, 0.2], [0, 0, 0, 0.1]]}},
            r"world\.wrist\.keyframes\[1\] time must be greater",
        ),
        ({"wrist": {"frames": []}}, r"world\.wrist\.frames is not a known key"),
    ],
)
def test_errors_name_the_field(d, message):
    with pytest.raises(WorldSpecError, match=message):
        WorldSpec.from_dict(d)


def test_error_is_value_error():
    with pytest.raises(ValueError):
        WorldSpec.from_dict({"objects": "nope"})
