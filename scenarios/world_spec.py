"""Declarative description of the simulated world, built from a plain dict.

The dict is the ``[world]`` table of a scenario TOML file (parsed elsewhere)::

    gravity_m_s2 = 9.81
    gravity_dir = [0.0, 0.0, -1.0]  # world frame, normalised; e.g. [-1, 0, 0]: the arm
                                    # holds the hand turned palm-vertical (coin pick)
    initial_joint_rad = [[0.0, 0.5], [0.0, 0.5]]   # per finger of the hand (theta1, theta2);
                                                    # default (0.0, 0.5) for every finger
    [[objects]]                                     # zero or more
    name = "scale"              # unique, [a-z0-9_]+
    shape = "box"               # box | sphere | cylinder
    size_m = [0.12, 0.06, 0.02] # box: full extents along world x, y, z
    radius_m = 0.03             # sphere, cylinder
    length_m = 0.06             # cylinder; its axis is world Y (normal to a yaw-0 finger plane)
    position_m = [0.0, 0.0, -0.1]   # world frame, centre of the object
    mass_kg = 0.0               # 0 = static (fixed) object
    friction = 0.8              # lateral
    rolling_friction = 0.0
    spinning_friction = 0.0
    restitution = 0.0
    scale = false               # its contact normal force is reported as the scale reading
    planar = false              # constrain to world X-Z, a yaw-0 finger plane (translation
                                # in it, rotation about Y); needs mass_kg > 0
    [wrist]                     # palm centre, world frame, piecewise linear, held after the
    keyframes = [[0.0, 0.0, 0.0, 0.25], [1.0, 0.0, 0.0, 0.20]]   # [t_s, x_m, y_m, z_m]
    [wrist.shake]               # optional sinusoidal shake on top (wrist_motion.py)

World frame: Z up, gravity along -Z; the finger plane is world X-Z (hand X = world X, hand
Y = world Z, offset by the wrist position); a finger with ``yaw_rad`` has its plane turned
about world Z (hand_model.params). ``planar`` objects stay in the world X-Z plane.
Required per object: ``name``, ``shape``, its dimensions and ``position_m``; everything
else has the defaults above. Unknown keys are errors (they are nearly always typos). Every
error is a :class:`WorldSpecError` whose message starts with the dotted path of the
offending field, e.g.
``world.objects[2].radius_m must be > 0 (got -0.01)``.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from qddhand.hand_model.errors import TableError
from qddhand.hand_model.maths import Vec3
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.tables import (
    array,
    boolean,
    choice,
    entry,
    raising,
    reject_unknown,
    require,
    string,
    table,
    vector,
)
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.wrist_motion import ShakeSpec

SHAPES = ("box", "sphere", "cylinder")
_NAME_RE = re.compile(r"[a-z0-9_]+")


class WorldSpecError(ScenarioError, TableError):
    """An invalid world description; the message names the field (a scenario error, and a
    table error for :func:`~qddhand.hand_model.tables.raising`)."""


@dataclass(frozen=True)
class ObjectSpec:
    """One rigid object. Dimensions not used by its shape are 0."""

    name: str
    shape: str
    position_m: Vec3
    size_m: Vec3 = (0.0, 0.0, 0.0)  # box: full extents along world x, y, z
    radius_m: float = 0.0  # sphere, cylinder
    length_m: float = 0.0  # cylinder, along world Y
    mass_kg: float = 0.0  # 0 = static
    friction: float = 0.8
    rolling_friction: float = 0.0
    spinning_friction: float = 0.0
    restitution: float = 0.0
    scale: bool = False
    planar: bool = False
    on: str = ""  # rest on top of this (earlier) object: position_m z is then ignored

    @property
    def is_static(self) -> bool:
        return self.mass_kg == 0.0

    @property
    def reported(self) -> bool:
        """Whether the object appears in WorldTruth.objects (dynamic or a scale)."""
        return self.mass_kg > 0.0 or self.scale

    @staticmethod
    def from_dict(d: object, path: str) -> ObjectSpec:
        t = table(d, path)
        known = (
            "name",
            "shape",
            "size_m",
            "radius_m",
            "length_m",
            "position_m",
            "mass_kg",
            "friction",
            "rolling_friction",
            "spinning_friction",
            "restitution",
            "scale",
            "planar",
            "on",
        )
        reject_unknown(t, known, path)
        require(t, ("name", "shape", "position_m"), path)
        name = t["name"]
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            raise WorldSpecError(f"{path}.name must match [a-z0-9_]+ (got {name!r})")
        shape = choice(t["shape"], f"{path}.shape", SHAPES)

        needed = {"box": ("size_m",), "sphere": ("radius_m",), "cylinder": ("radius_m", "length_m")}
        for key in ("size_m", "radius_m", "length_m"):
            if key in needed[shape] and key not in t:
                raise WorldSpecError(f"{path}.{key} is required for shape {shape!r}")
            if key in t and key not in needed[shape]:
                raise WorldSpecError(f"{path}.{key} does not apply to shape {shape!r}")
        mass = entry(t, path, "mass_kg", 0.0, minimum=0.0)
        planar = entry(t, path, "planar", False, boolean)
        if planar and mass == 0.0:
            raise WorldSpecError(f"{path}.planar needs mass_kg > 0 (a static object cannot move)")
        # the dimensions its shape does not use are absent (checked above): 0
        return ObjectSpec(
            name=name,
            shape=shape,
            position_m=entry(t, path, "position_m", check=vector, n=3),
            size_m=entry(t, path, "size_m", check=vector, n=3, positive=True) or (0.0, 0.0, 0.0),
            radius_m=entry(t, path, "radius_m", positive=True) or 0.0,
            length_m=entry(t, path, "length_m", positive=True) or 0.0,
            mass_kg=mass,
            friction=entry(t, path, "friction", 0.8, minimum=0.0),
            rolling_friction=entry(t, path, "rolling_friction", 0.0, minimum=0.0),
            spinning_friction=entry(t, path, "spinning_friction", 0.0, minimum=0.0),
            restitution=entry(t, path, "restitution", 0.0, minimum=0.0, maximum=1.0),
            scale=entry(t, path, "scale", False, boolean),
            planar=planar,
            on=entry(t, path, "on", "", string),
        )

    @property
    def half_height_m(self) -> float:
        """Half extent along world Z (cylinders lie along world Y)."""
        return self.size_m[2] / 2.0 if self.shape == "box" else self.radius_m

    @property
    def top_z_m(self) -> float:
        return self.position_m[2] + self.half_height_m


@dataclass(frozen=True)
class DisturbanceSpec:
    """An external wrench on a dynamic object: world-frame force (at its centre of mass)
    and torque, constant over [t_s, t_s + duration_s) (``[[world.disturbances]]``)."""

    object: str
    t_s: float
    duration_s: float
    force_n: Vec3 = (0.0, 0.0, 0.0)
    torque_nm: Vec3 = (0.0, 0.0, 0.0)

    def active(self, t_s: float) -> bool:
        return self.t_s <= t_s < self.t_s + self.duration_s

    @staticmethod
    def from_dict(d: object, path: str) -> DisturbanceSpec:
        t = table(d, path)
        reject_unknown(t, ("object", "t_s", "duration_s", "force_n", "torque_nm"), path)
        require(t, ("object", "t_s", "duration_s"), path)
        return DisturbanceSpec(
            object=entry(t, path, "object", check=string),
            t_s=entry(t, path, "t_s", minimum=0.0),
            duration_s=entry(t, path, "duration_s", positive=True),
            force_n=entry(t, path, "force_n", (0.0, 0.0, 0.0), vector, n=3),
            torque_nm=entry(t, path, "torque_nm", (0.0, 0.0, 0.0), vector, n=3),
        )


DEFAULT_WRIST_M: Vec3 = (0.0, 0.0, 0.25)


@dataclass(frozen=True)
class WristSpec:
    """Palm-centre trajectory in the world frame: piecewise linear between keyframes
    (t_s, x, y, z) with strictly increasing times, held constant before the first and after
    the last keyframe; plus an optional shake (``[world.wrist.shake]``, see
    :mod:`qddhand.scenarios.wrist_motion`) added on top."""

    keyframes: tuple[tuple[float, float, float, float], ...] = ((0.0, *DEFAULT_WRIST_M),)
    shake: ShakeSpec | None = None
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.keyframes:
            raise WorldSpecError("world.wrist.keyframes must hold at least one keyframe")
        object.__setattr__(self, "_times", tuple(k[0] for k in self.keyframes))

    @staticmethod
    def from_dict(d: object, path: str, objects: Sequence[ObjectSpec] = ()) -> WristSpec:
        t = table(d, path)
        reject_unknown(t, ("keyframes", "dip", "shake"), path)
        if "shake" in t:
            shake = ShakeSpec.from_dict(t["shake"], f"{path}.shake")
            path_only = {k: v for k, v in t.items() if k != "shake"}
            return dataclasses.replace(WristSpec.from_dict(path_only, path, objects), shake=shake)
        if "dip" in t:
            if "keyframes" in t:
                raise WorldSpecError(f"{path}: give keyframes or dip, not both")
            return WristSpec(keyframes=_dip_keyframes(t["dip"], f"{path}.dip", objects))
        if "keyframes" not in t:
            return WristSpec()
        kpath = f"{path}.keyframes"
        raw = array(t["keyframes"], kpath, "[t_s, x_m, y_m, z_m]", non_empty=True)
        frames = []
        for i, k in enumerate(raw):
            v = vector(k, f"{kpath}[{i}]", 4)
            if frames and v[0] <= frames[-1][0]:
                raise WorldSpecError(
                    f"{kpath}[{i}] time must be greater than the previous keyframe's "
                    f"(got {v[0]} after {frames[-1][0]})"
                )
            frames.append(v)
        return WristSpec(keyframes=tuple(frames))

    def position_at(self, t_s: float) -> Vec3:
        """Wrist position at time t_s (world frame, m)."""
        return self._add_shake(self._keyframe_position_at(t_s), t_s, "offset_at")

    def velocity_at(self, t_s: float) -> Vec3:
        """Wrist velocity at time t_s (m/s)."""
        return self._add_shake(self._keyframe_velocity_at(t_s), t_s, "velocity_at")

    def _add_shake(self, v: Vec3, t_s: float, what: str) -> Vec3:
        if self.shake is None:
            return v
        d = getattr(self.shake, what)(t_s)
        return (v[0] + d[0], v[1] + d[1], v[2] + d[2])

    def _keyframe_position_at(self, t_s: float) -> Vec3:
        k = self.keyframes
        i = bisect.bisect_right(self._times, t_s)
        if i == 0:
            return (k[0][1], k[0][2], k[0][3])
        if i == len(k):
            return (k[-1][1], k[-1][2], k[-1][3])
        t0, x0, y0, z0 = k[i - 1]
        t1, x1, y1, z1 = k[i]
        a = (t_s - t0) / (t1 - t0)
        return (x0 + a * (x1 - x0), y0 + a * (y1 - y0), z0 + a * (z1 - z0))

    def _keyframe_velocity_at(self, t_s: float) -> Vec3:
        """The slope of the keyframe segment containing t_s."""
        k = self.keyframes
        i = bisect.bisect_right(self._times, t_s)
        if i == 0 or i == len(k):
            return (0.0, 0.0, 0.0)
        t0, x0, y0, z0 = k[i - 1]
        t1, x1, y1, z1 = k[i]
        dt = t1 - t0
        return ((x1 - x0) / dt, (y1 - y0) / dt, (z1 - z0) / dt)


def _dip_keyframes(
    d: object, path: str, objects: Sequence[ObjectSpec]
) -> tuple[tuple[float, float, float, float], ...]:
    """A fast vertical dip with no pause at the bottom (smack-and-snatch)::

        [world.wrist.dip]
        start_z_m = 0.30        # wrist height before and after
        bottom_z_m = 0.12       # or: above = "ball", clearance_m = 0.02, aim_error_m = 0.0
        speed_m_s = 0.5         # down and up
        t0_s = 0.2              # start of the descent
        lift_z_m = 0.30         # height reached on the way up (default start_z_m)
        x_m = 0.0, y_m = 0.0

    ``above``: the bottom is ``clearance_m`` above the named object's top plus
    ``aim_error_m`` (the arm sees the object's top, not the table under it).
    """
    t = table(d, path)
    known = (
        "start_z_m",
        "bottom_z_m",
        "above",
        "clearance_m",
        "aim_error_m",
        "speed_m_s",
        "t0_s",
        "lift_z_m",
        "x_m",
        "y_m",
    )
    reject_unknown(t, known, path)
    require(t, ("start_z_m", "speed_m_s"), path)
    z0 = entry(t, path, "start_z_m")
    if "above" in t:
        name = t["above"]
        match = [o for o in objects if o.name == name]
        if not match:
            raise WorldSpecError(f"{path}.above: no object named {name!r}")
        zb = (
            match[0].top_z_m
            + entry(t, path, "clearance_m", 0.02, minimum=0.0)
            + entry(t, path, "aim_error_m", 0.0)
        )
    elif "bottom_z_m" in t:
        zb = entry(t, path, "bottom_z_m")
    else:
        raise WorldSpecError(f"{path}: bottom_z_m or above is required")
    if zb >= z0:
        raise WorldSpecError(f"{path}: the bottom ({zb:.4f}) must be below start_z_m ({z0})")
    v = entry(t, path, "speed_m_s", positive=True)
    t0 = entry(t, path, "t0_s", 0.2, minimum=0.0)
    z1 = entry(t, path, "lift_z_m", z0)
    x = entry(t, path, "x_m", 0.0)
    y = entry(t, path, "y_m", 0.0)
    t1 = t0 + (z0 - zb) / v
    t2 = t1 + abs(z1 - zb) / v
    frames = [(0.0, x, y, z0)]
    if t0 > 0.0:
        frames.append((t0, x, y, z0))
    return (*frames, (t1, x, y, zb), (t2, x, y, z1))


@dataclass(frozen=True)
class WorldSpec:
    """The whole world: gravity, initial finger posture, objects and the wrist motion."""

    gravity_m_s2: float = 9.81
    gravity_dir: Vec3 = (0.0, 0.0, -1.0)  # unit vector, world frame
    initial_joint_rad: tuple[tuple[float, float], ...] = ((0.0, 0.5), (0.0, 0.5))
    objects: tuple[ObjectSpec, ...] = ()
    wrist: WristSpec = field(default_factory=WristSpec)
    disturbances: tuple[DisturbanceSpec, ...] = ()

    @staticmethod
    @raising(WorldSpecError)
    def from_dict(
        d: Mapping[str, Any] | None = None, path: str = "world", n_fingers: int = 2
    ) -> WorldSpec:
        """Validate and build for a hand of ``n_fingers`` fingers (per-finger arrays have as
        many rows; the paper's 2 by default); raises WorldSpecError naming the field
        (``path`` prefix)."""
        t = table({} if d is None else d, path)
        reject_unknown(
            t,
            (
                "gravity_m_s2",
                "gravity_dir",
                "initial_joint_rad",
                "objects",
                "wrist",
                "disturbances",
            ),
            path,
        )
        gravity = entry(t, path, "gravity_m_s2", 9.81, minimum=0.0)
        g_dir = entry(t, path, "gravity_dir", (0.0, 0.0, -1.0), vector, n=3)
        g_norm = math.hypot(*g_dir)
        if g_norm == 0.0:
            raise WorldSpecError(f"{path}.gravity_dir must not be the zero vector")

        ipath = f"{path}.initial_joint_rad"
        ij = array(
            t.get("initial_joint_rad", ((0.0, 0.5),) * n_fingers),
            ipath,
            "[theta1, theta2] pairs (one per finger of the hand)",
            n=n_fingers,
        )
        initial = tuple(vector(q, f"{ipath}[{f}]", 2) for f, q in enumerate(ij))

        raw_objects = t.get("objects", [])
        opath = f"{path}.objects"
        if isinstance(raw_objects, Mapping):
            # a table of tables keyed by name (lets --set world.objects.ball.radius_m=...)
            named = []
            for key, value in raw_objects.items():
                od = dict(table(value, f"{opath}.{key}"))
                if od.setdefault("name", key) != key:
                    raise WorldSpecError(f"{opath}.{key}.name must be {key!r} (its key)")
                named.append(od)
            raw_objects = named
        objects = []
        seen: set[str] = set()
        for i, od in enumerate(array(raw_objects, opath, "tables")):
            o = ObjectSpec.from_dict(od, f"{opath}[{i}]")
            if o.name in seen:
                raise WorldSpecError(f"{opath}[{i}].name {o.name!r} is not unique")
            seen.add(o.name)
            if o.on:
                base = [b for b in objects if b.name == o.on]
                if not base:
                    raise WorldSpecError(f"{opath}[{i}].on: no earlier object named {o.on!r}")
                z = base[0].top_z_m + o.half_height_m
                o = dataclasses.replace(o, position_m=(o.position_m[0], o.position_m[1], z))
            objects.append(o)

        wrist = WristSpec.from_dict(t.get("wrist", {}), f"{path}.wrist", objects)
        dpath = f"{path}.disturbances"
        disturbances = []
        for i, dd in enumerate(array(t.get("disturbances", []), dpath, "tables")):
            dist = DisturbanceSpec.from_dict(dd, f"{dpath}[{i}]")
            match = [o for o in objects if o.name == dist.object]
            if not match or match[0].is_static:
                raise WorldSpecError(f"{dpath}[{i}].object {dist.object!r} is not a dynamic object")
            disturbances.append(dist)
        return WorldSpec(
            gravity_m_s2=gravity,
            gravity_dir=(g_dir[0] / g_norm, g_dir[1] / g_norm, g_dir[2] / g_norm),
            initial_joint_rad=initial,
            objects=tuple(objects),
            wrist=wrist,
            disturbances=tuple(disturbances),
        )

    def check_joint_limits(self, params: HandParams) -> None:
        """One initial posture per finger of the hand, within its joint limits (rad)."""
        n = len(self.initial_joint_rad)
        if n != params.n_fingers:
            raise WorldSpecError(
                f"world.initial_joint_rad has {n} pairs for a hand of {params.n_fingers} fingers"
            )
        for f, finger in enumerate(params.fingers):
            for j in range(2):
                theta = self.initial_joint_rad[f][j]
                if not finger.joint_lower_rad[j] <= theta <= finger.joint_upper_rad[j]:
                    raise WorldSpecError(
                        f"world.initial_joint_rad[{f}][{j}] = {theta} is outside the joint "
                        f"limits [{finger.joint_lower_rad[j]}, {finger.joint_upper_rad[j]}]"
                    )

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)
