"""Declarative description of the simulated world, built from a plain dict.

The dict is the ``[world]`` table of a scenario TOML file (parsed elsewhere)::

    gravity_m_s2 = 9.81
    initial_joint_rad = [[0.0, 0.5], [0.0, 0.5]]   # per finger (theta1, theta2)
    [[objects]]                                     # zero or more
    name = "scale"              # unique, [a-z0-9_]+
    shape = "box"               # box | sphere | cylinder
    size_m = [0.12, 0.06, 0.02] # box: full extents along world x, y, z
    radius_m = 0.03             # sphere, cylinder
    length_m = 0.06             # cylinder; its axis is world Y (normal to the finger plane)
    position_m = [0.0, 0.0, -0.1]   # world frame, centre of the object
    mass_kg = 0.0               # 0 = static (fixed) object
    friction = 0.8              # lateral
    rolling_friction = 0.0
    spinning_friction = 0.0
    restitution = 0.0
    scale = false               # its contact normal force is reported as the scale reading
    planar = false              # constrain to the finger plane (X-Z translation, rotation
                                # about Y); needs mass_kg > 0
    [wrist]                     # palm centre, world frame, piecewise linear, held after the
    keyframes = [[0.0, 0.0, 0.0, 0.25], [1.0, 0.0, 0.0, 0.20]]   # [t_s, x_m, y_m, z_m]

World frame: Z up, gravity along -Z; the finger plane is world X-Z (hand X = world X, hand
Y = world Z, offset by the wrist position). Required per object: ``name``, ``shape``, its
dimensions and ``position_m``; everything else has the defaults above. Unknown keys are
errors (they are nearly always typos). Every error is a :class:`WorldSpecError` whose message
starts with the dotted path of the offending field, e.g.
``world.objects[2].radius_m must be > 0 (got -0.01)``.
"""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

SHAPES = ("box", "sphere", "cylinder")
_NAME_RE = re.compile(r"[a-z0-9_]+")

Vec3 = tuple[float, float, float]


class WorldSpecError(ValueError):
    """An invalid world description; the message names the field."""


# ---------------------------------------------------------------------------------------
# small validators; `path` is the dotted field name used in messages


def _number(value: object, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WorldSpecError(f"{path} must be a number (got {value!r})")
    if not math.isfinite(value):
        raise WorldSpecError(f"{path} must be finite (got {value!r})")
    return float(value)


def _positive(value: object, path: str) -> float:
    x = _number(value, path)
    if x <= 0.0:
        raise WorldSpecError(f"{path} must be > 0 (got {x})")
    return x


def _non_negative(value: object, path: str) -> float:
    x = _number(value, path)
    if x < 0.0:
        raise WorldSpecError(f"{path} must be >= 0 (got {x})")
    return x


def _bool(value: object, path: str) -> bool:
    if not isinstance(value, bool):
        raise WorldSpecError(f"{path} must be true or false (got {value!r})")
    return value


def _numbers(value: object, n: int, path: str) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or len(value) != n:
        raise WorldSpecError(f"{path} must be an array of {n} numbers (got {value!r})")
    return tuple(_number(v, f"{path}[{i}]") for i, v in enumerate(value))


def _table(value: object, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise WorldSpecError(f"{path} must be a table (got {value!r})")
    return value


def _reject_unknown(d: Mapping[str, Any], known: Sequence[str], path: str) -> None:
    for key in d:
        if key not in known:
            raise WorldSpecError(
                f"{path}.{key} is not a known key (known: {', '.join(sorted(known))})"
            )


# ---------------------------------------------------------------------------------------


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

    @property
    def is_static(self) -> bool:
        return self.mass_kg == 0.0

    @property
    def reported(self) -> bool:
        """Whether the object appears in WorldTruth.objects (dynamic or a scale)."""
        return self.mass_kg > 0.0 or self.scale

    @staticmethod
    def from_dict(d: object, path: str) -> ObjectSpec:
        t = _table(d, path)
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
        )
        _reject_unknown(t, known, path)
        for key in ("name", "shape", "position_m"):
            if key not in t:
                raise WorldSpecError(f"{path}.{key} is required")
        name = t["name"]
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            raise WorldSpecError(f"{path}.name must match [a-z0-9_]+ (got {name!r})")
        shape = t["shape"]
        if shape not in SHAPES:
            raise WorldSpecError(f"{path}.shape must be one of {', '.join(SHAPES)} (got {shape!r})")

        needed = {"box": ("size_m",), "sphere": ("radius_m",), "cylinder": ("radius_m", "length_m")}
        for key in ("size_m", "radius_m", "length_m"):
            if key in needed[shape] and key not in t:
                raise WorldSpecError(f"{path}.{key} is required for shape {shape!r}")
            if key in t and key not in needed[shape]:
                raise WorldSpecError(f"{path}.{key} does not apply to shape {shape!r}")
        size: Vec3 = (0.0, 0.0, 0.0)
        if "size_m" in t:
            raw = _numbers(t["size_m"], 3, f"{path}.size_m")
            for i, v in enumerate(raw):
                if v <= 0.0:
                    raise WorldSpecError(f"{path}.size_m[{i}] must be > 0 (got {v})")
            size = (raw[0], raw[1], raw[2])
        radius = _positive(t["radius_m"], f"{path}.radius_m") if "radius_m" in t else 0.0
        length = _positive(t["length_m"], f"{path}.length_m") if "length_m" in t else 0.0
        pos = _numbers(t["position_m"], 3, f"{path}.position_m")

        mass = _non_negative(t.get("mass_kg", 0.0), f"{path}.mass_kg")
        friction = _non_negative(t.get("friction", 0.8), f"{path}.friction")
        rolling = _non_negative(t.get("rolling_friction", 0.0), f"{path}.rolling_friction")
        spinning = _non_negative(t.get("spinning_friction", 0.0), f"{path}.spinning_friction")
        restitution = _non_negative(t.get("restitution", 0.0), f"{path}.restitution")
        if restitution > 1.0:
            raise WorldSpecError(f"{path}.restitution must be <= 1 (got {restitution})")
        scale = _bool(t.get("scale", False), f"{path}.scale")
        planar = _bool(t.get("planar", False), f"{path}.planar")
        if planar and mass == 0.0:
            raise WorldSpecError(f"{path}.planar needs mass_kg > 0 (a static object cannot move)")
        return ObjectSpec(
            name=name,
            shape=shape,
            position_m=(pos[0], pos[1], pos[2]),
            size_m=size,
            radius_m=radius,
            length_m=length,
            mass_kg=mass,
            friction=friction,
            rolling_friction=rolling,
            spinning_friction=spinning,
            restitution=restitution,
            scale=scale,
            planar=planar,
        )


DEFAULT_WRIST_M: Vec3 = (0.0, 0.0, 0.25)


@dataclass(frozen=True)
class WristSpec:
    """Palm-centre trajectory in the world frame: piecewise linear between keyframes
    (t_s, x, y, z) with strictly increasing times, held constant before the first and after
    the last keyframe."""

    keyframes: tuple[tuple[float, float, float, float], ...] = ((0.0, *DEFAULT_WRIST_M),)
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.keyframes:
            raise WorldSpecError("world.wrist.keyframes must hold at least one keyframe")
        object.__setattr__(self, "_times", tuple(k[0] for k in self.keyframes))

    @staticmethod
    def from_dict(d: object, path: str) -> WristSpec:
        t = _table(d, path)
        _reject_unknown(t, ("keyframes",), path)
        if "keyframes" not in t:
            return WristSpec()
        raw = t["keyframes"]
        kpath = f"{path}.keyframes"
        if isinstance(raw, str | bytes) or not isinstance(raw, Sequence) or not raw:
            raise WorldSpecError(f"{kpath} must be a non-empty array of [t_s, x_m, y_m, z_m]")
        frames = []
        for i, k in enumerate(raw):
            v = _numbers(k, 4, f"{kpath}[{i}]")
            if frames and v[0] <= frames[-1][0]:
                raise WorldSpecError(
                    f"{kpath}[{i}] time must be greater than the previous keyframe's "
                    f"(got {v[0]} after {frames[-1][0]})"
                )
            frames.append((v[0], v[1], v[2], v[3]))
        return WristSpec(keyframes=tuple(frames))

    def position_at(self, t_s: float) -> Vec3:
        """Wrist position at time t_s (world frame, m)."""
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

    def velocity_at(self, t_s: float) -> Vec3:
        """Wrist velocity at time t_s (m/s): the slope of the segment containing t_s."""
        k = self.keyframes
        i = bisect.bisect_right(self._times, t_s)
        if i == 0 or i == len(k):
            return (0.0, 0.0, 0.0)
        t0, x0, y0, z0 = k[i - 1]
        t1, x1, y1, z1 = k[i]
        dt = t1 - t0
        return ((x1 - x0) / dt, (y1 - y0) / dt, (z1 - z0) / dt)


@dataclass(frozen=True)
class WorldSpec:
    """The whole world: gravity, initial finger posture, objects and the wrist motion."""

    gravity_m_s2: float = 9.81
    initial_joint_rad: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.5), (0.0, 0.5))
    objects: tuple[ObjectSpec, ...] = ()
    wrist: WristSpec = field(default_factory=WristSpec)

    @staticmethod
    def from_dict(d: Mapping[str, Any] | None = None, path: str = "world") -> WorldSpec:
        """Validate and build; raises WorldSpecError naming the field (``path`` prefix)."""
        t = _table({} if d is None else d, path)
        _reject_unknown(t, ("gravity_m_s2", "initial_joint_rad", "objects", "wrist"), path)
        gravity = _non_negative(t.get("gravity_m_s2", 9.81), f"{path}.gravity_m_s2")

        ij = t.get("initial_joint_rad", [[0.0, 0.5], [0.0, 0.5]])
        ipath = f"{path}.initial_joint_rad"
        if isinstance(ij, str | bytes) or not isinstance(ij, Sequence) or len(ij) != 2:
            raise WorldSpecError(f"{ipath} must be an array of 2 [theta1, theta2] pairs")
        q0 = _numbers(ij[0], 2, f"{ipath}[0]")
        q1 = _numbers(ij[1], 2, f"{ipath}[1]")

        raw_objects = t.get("objects", [])
        opath = f"{path}.objects"
        if isinstance(raw_objects, str | bytes) or not isinstance(raw_objects, Sequence):
            raise WorldSpecError(f"{opath} must be an array of tables")
        objects = []
        seen: set[str] = set()
        for i, od in enumerate(raw_objects):
            o = ObjectSpec.from_dict(od, f"{opath}[{i}]")
            if o.name in seen:
                raise WorldSpecError(f"{opath}[{i}].name {o.name!r} is not unique")
            seen.add(o.name)
            objects.append(o)

        wrist = WristSpec.from_dict(t.get("wrist", {}), f"{path}.wrist")
        return WorldSpec(
            gravity_m_s2=gravity,
            initial_joint_rad=((q0[0], q0[1]), (q1[0], q1[1])),
            objects=tuple(objects),
            wrist=wrist,
        )

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)
