"""Physical parameters of the hand, validated, with a TOML loader.

HAND FRAME (fixed; other code relies on it): origin at the centre of the palm surface, X
horizontal between the fingers (toward finger 1), Y vertical up (the palm normal); the
fingers hang toward -Y. Joint zero = finger straight down; positive joint angles close the
finger toward the centre. A finger is a planar 2R chain in its local frame
    x_l = L1 cos t1 + L2 cos(t1 + t2),   y_l = L1 sin t1 + L2 sin(t1 + t2)
mapped into its plane's coordinates as x = base_x + side * y_l, y = base_y - x_l.
A finger's plane is the hand's X-Y plane turned about Y by its ``yaw_rad`` (0 for both of
the paper's fingers): every per-finger (x, y) (kinematics, messages, tasks, scenarios) is
in that finger's own plane coordinates, x along the turned X axis.

The finger count is the length of ``HandParams.fingers``: 2 for the paper's hand, 1 to
MAX_FINGERS accepted. Packaged hands: ``hand_model/hands/NAME.toml`` (load_params(NAME)).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from qddhand.hand_model.errors import ParamError
from qddhand.hand_model.maths import Vec3
from qddhand.hand_model.tables import integer, number, raising, vector


def _field(obj: object, name: str, check: Callable[..., Any] = number, **kw: Any) -> Any:
    """Check dataclass field ``name`` with a :mod:`qddhand.hand_model.tables` function (default
    :func:`~qddhand.hand_model.tables.number`) and store the checked value (floats, tuples)."""
    with raising(ParamError):
        value = check(getattr(obj, name), name, **kw)
    object.__setattr__(obj, name, value)
    return value


@dataclass(frozen=True)
class MotorParams:
    """One BLDC motor and its driver (BDUAV 5010 class, 360 KV, DRV8302, 12 V bus).

    Convention: amplitude-invariant Clarke transform, so i_q is the amplitude of the phase
    current space vector; KV is defined on the peak line-to-line back-EMF (no-load speed
    = KV * V_bus with SVPWM); torque = 1.5 * p * lambda * i_q = kt * i_q.

    current_limit_a derivation: at the reference press posture theta = (0.0, 0.8) rad a
    purely vertical fingertip force F loads only motor 1 (n2 = 1 makes tau_q2 = 0) with
    tau_q1 = F * L2 * sin(0.8) / n1. With F = 8.2 N (paper), L2 = 0.05031 m, n1 = 2.57:
    tau_q1 = 0.11515 Nm, i_q = tau_q1 / kt = 0.11515 / 0.022972 = 5.0127 A -> 5.01 A.

    quiescent_current_a derivation: for a static press along -Y at that posture the supply
    current is I = I0 + c F^2 / V with c = 1.5 R (L2 sin(0.8) / (n1 kt))^2 = 0.11211 W/N^2
    (copper loss only). F / I peaks at F* = sqrt(I0 V / c); F* = 2.2 N ("just over 2 N",
    paper) gives I0 = c F*^2 / V = 0.0452 A -> 0.045 A (F* = 2.195 N).
    """

    kv_rpm_per_v: float = 360.0  # rpm/V, peak line-to-line; paper
    pole_pairs: int = 7  # 14 magnets; paper (BDUAV 5010 class)
    # ohm per phase (wye); chosen: typical 5010 ~360 KV winding (0.2-0.4 ohm line-to-line)
    phase_resistance_ohm: float = 0.20
    # H per phase, L_d = L_q; chosen: typical 5010 outer rotor (tens of uH)
    phase_inductance_h: float = 80e-6
    # kg m^2; chosen: 5010 outer rotor bell (~60 g at ~25 mm radius)
    rotor_inertia_kgm2: float = 3.0e-5
    current_limit_a: float = 5.01  # A, i_q limit; derived (class docstring): 8.2 N fingertip
    bus_voltage_v: float = 12.0  # V; paper
    # A, whole hand, motors idle; derived (class docstring): efficiency peak at 2.2 N
    quiescent_current_a: float = 0.045
    current_bandwidth_hz: float = 500.0  # Hz, current loop; chosen: well above 200 Hz outer loop
    foc_substeps: int = 10  # electrical sub-steps per 1 ms tick; chosen: 10 kHz like an MCU loop
    # Winding thermal model (hand_model.thermal); chosen for a 5010 motor inside the hand's
    # base: 8 K/W to ambient and 30 J/K (about 60 g of copper and iron), time constant 4 min,
    # so the current limit is sustainable about 2 min from cold before derating starts.
    thermal_resistance_k_per_w: float = 8.0
    thermal_capacitance_j_per_k: float = 30.0
    ambient_c: float = 25.0  # degC
    derate_start_c: float = 80.0  # degC: full current limit below
    max_winding_c: float = 120.0  # degC: zero current at and above (enamel class-B margin)

    def __post_init__(self) -> None:
        _field(self, "kv_rpm_per_v", positive=True)
        _field(self, "pole_pairs", integer, minimum=1)
        for name in (
            "phase_resistance_ohm",
            "phase_inductance_h",
            "rotor_inertia_kgm2",
            "current_limit_a",
            "bus_voltage_v",
            "current_bandwidth_hz",
            "thermal_resistance_k_per_w",
            "thermal_capacitance_j_per_k",
        ):
            _field(self, name, positive=True)
        if (
            not _field(self, "ambient_c")
            < _field(self, "derate_start_c")
            < _field(self, "max_winding_c")
        ):
            raise ParamError(
                "thermal limits must satisfy ambient_c < derate_start_c < max_winding_c "
                f"(got {self.ambient_c}, {self.derate_start_c}, {self.max_winding_c})"
            )
        _field(self, "quiescent_current_a", minimum=0.0)
        _field(self, "foc_substeps", integer, minimum=1)

    @property
    def kt_nm_per_a(self) -> float:
        """Torque constant, Nm/A: 60 / (2 pi KV) * sqrt(3) / 2 (about 8.27 / KV)."""
        return 60.0 / (2.0 * math.pi * self.kv_rpm_per_v) * math.sqrt(3.0) / 2.0

    @property
    def flux_linkage_wb(self) -> float:
        """Rotor flux linkage amplitude lambda, Wb: kt / (1.5 p)."""
        return self.kt_nm_per_a / (1.5 * self.pole_pairs)

    @property
    def torque_limit_nm(self) -> float:
        """Largest motor torque, Nm: kt * current_limit_a."""
        return self.kt_nm_per_a * self.current_limit_a

    @property
    def max_voltage_v(self) -> float:
        """Largest phase voltage amplitude, V: bus / sqrt(3) (SVPWM linear range)."""
        return self.bus_voltage_v / math.sqrt(3.0)


@dataclass(frozen=True)
class FingerParams:
    """One planar 2R finger; see the module docstring for the frame and sign conventions.
    ``base_xy_m`` and every (x, y) of this finger are in its own plane's coordinates."""

    # m; the paper gives only the total 105.31 mm; chosen split 55.00 + 50.31 mm
    link1_m: float = 0.055
    link2_m: float = 0.05031
    base_xy_m: tuple[float, float] = (-0.040, 0.0)  # m, joint 1 in the hand frame; chosen
    side: int = 1  # +1: closes toward +X (finger 0), -1: closes toward -X (finger 1)
    # rad, physical joint limits (t1, t2); chosen: plausible 3D-printed finger travel
    joint_lower_rad: tuple[float, float] = (-0.6, -0.2)
    joint_upper_rad: tuple[float, float] = (1.9, 2.4)
    # kg, each link (3D-printed, light; centre of mass at mid-length); chosen
    link_mass_kg: float = 0.015
    tip_mass_kg: float = 0.002  # kg, fingertip pad at the end of link 2; chosen
    # rad, the finger's plane turned about the palm normal (hand Y = world Z, counter-
    # clockwise seen from above) from the hand's X-Y plane; within [-2 pi, 2 pi]
    yaw_rad: float = 0.0

    @property
    def plane_axis(self) -> tuple[float, float]:
        """The plane's x axis in the palm, (cos yaw, sin yaw) along (world X, world Y)."""
        return (math.cos(self.yaw_rad), math.sin(self.yaw_rad))

    def in_palm(self, xy_m: Sequence[float]) -> Vec3:
        """A point (x, y) of this finger's plane in the palm frame (world axes at the wrist
        point: X, Y horizontal, Z = hand Y), m."""
        c, s = self.plane_axis
        x = float(xy_m[0])
        return (c * x, s * x, float(xy_m[1]))

    def in_plane(self, palm_m: Sequence[float]) -> tuple[float, float]:
        """A palm-frame point (m) projected onto this finger's plane: (x, y) there."""
        c, s = self.plane_axis
        return (c * palm_m[0] + s * palm_m[1], palm_m[2])

    def __post_init__(self) -> None:
        for name in ("link1_m", "link2_m", "link_mass_kg", "tip_mass_kg"):
            _field(self, name, positive=True)
        _field(self, "yaw_rad", minimum=-2.0 * math.pi, maximum=2.0 * math.pi)
        _field(self, "base_xy_m", vector, n=2)
        side = self.side
        if isinstance(side, bool) or side not in (1, -1):
            raise ParamError(f"side must be +1 or -1 (got {side!r})")
        lower = _field(self, "joint_lower_rad", vector, n=2)
        upper = _field(self, "joint_upper_rad", vector, n=2)
        for i in range(2):
            if lower[i] >= upper[i]:
                raise ParamError(
                    f"joint_lower_rad[{i}] must be < joint_upper_rad[{i}] "
                    f"(got {lower[i]} >= {upper[i]})"
                )


MAX_FINGERS = 4  # the most fingers a hand may have (every per-finger array: 1 to 4 rows)


def finger_index(value: object, path: str, n_fingers: int) -> int:
    """A finger number from a table at ``path``: 0 .. n_fingers - 1 (1.0 counts as 1: a
    control request's parameters are all numbers)."""
    return integer(value, path, minimum=0, maximum=n_fingers - 1, whole_floats=True)


def _default_fingers() -> tuple[FingerParams, ...]:
    return (FingerParams(), FingerParams(base_xy_m=(0.040, 0.0), side=-1))


@dataclass(frozen=True)
class HandParams:
    """The whole hand: transmission, encoder, motor and 1 to MAX_FINGERS fingers (the
    paper's two by default)."""

    n1: float = 2.57  # belt reduction; paper
    n2: float = 1.0  # bevel gear reduction of joint 2; paper
    encoder_cpr: int = 16384  # counts per motor revolution; paper
    motor: MotorParams = field(default_factory=MotorParams)  # every motor alike
    fingers: tuple[FingerParams, ...] = field(default_factory=_default_fingers)
    base_size_m: tuple[float, float] = (0.133, 0.120)  # m, palm width along X x depth; paper
    # rad, posture defining the max fingertip force: tip 90 mm below the palm near the
    # centre line, joint 2 bent so the vertical force has a moment arm L2 sin(0.8) on both
    # joints (well conditioned, far from the straight-finger singularity); chosen
    press_reference_joint_rad: tuple[float, float] = (0.0, 0.8)

    def __post_init__(self) -> None:
        for name in ("n1", "n2"):
            _field(self, name, positive=True)
        _field(self, "encoder_cpr", integer, minimum=4)
        if not isinstance(self.motor, MotorParams):
            raise ParamError(f"motor must be MotorParams (got {self.motor!r})")
        fingers = self.fingers
        if not isinstance(fingers, tuple | list) or not 1 <= len(fingers) <= MAX_FINGERS:
            raise ParamError(
                f"fingers must be a sequence of 1 to {MAX_FINGERS} FingerParams (got {fingers!r})"
            )
        for i, finger in enumerate(fingers):
            if not isinstance(finger, FingerParams):
                raise ParamError(f"fingers[{i}] must be FingerParams (got {finger!r})")
        object.__setattr__(self, "fingers", tuple(fingers))
        _field(self, "base_size_m", vector, n=2, positive=True)
        _field(self, "press_reference_joint_rad", vector, n=2)

    @property
    def n_fingers(self) -> int:
        """The finger count (1 to MAX_FINGERS); every per-finger array has this many rows."""
        return len(self.fingers)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), JSON-able, for recording metadata."""
        return _plain(dataclasses.asdict(self))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


DEFAULT_PARAMS = HandParams()


def _merge(base: dict[str, Any], update: Mapping[str, Any], prefix: str) -> None:
    """Merge a parsed TOML table into `base` in place, rejecting unknown keys."""
    for key, value in update.items():
        name = f"{prefix}{key}"
        if key not in base:
            raise ParamError(f"unknown parameter '{name}'")
        current = base[key]
        if isinstance(current, dict):
            if not isinstance(value, Mapping):
                raise ParamError(f"{name} must be a table (got {value!r})")
            _merge(current, value, f"{name}.")
        elif key == "fingers" and not prefix:
            if not isinstance(value, list) or not 1 <= len(value) <= MAX_FINGERS:
                raise ParamError(f"fingers must be an array of 1 to {MAX_FINGERS} tables")
            # finger i starts from the default hand's finger i, extra ones from finger 0's
            fingers = [
                copy.deepcopy(current[i if i < len(current) else 0]) for i in range(len(value))
            ]
            for i, entry in enumerate(value):
                if not isinstance(entry, Mapping):
                    raise ParamError(f"fingers[{i}] must be a table (got {entry!r})")
                _merge(fingers[i], entry, f"fingers[{i}].")
            base[key] = fingers
        else:
            base[key] = value


def _apply_override(base: dict[str, Any], dotted: str, value: object) -> None:
    """Set one dotted key such as 'motor.current_limit_a' or 'fingers.1.link2_m'."""
    node: Any = base
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, dict) and part in node:
            if last:
                if isinstance(node[part], dict) or (node is base and part == "fingers"):
                    raise ParamError(f"'{dotted}' is a group; override its fields instead")
                node[part] = value
            else:
                node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node) and not last:
            node = node[int(part)]
        else:
            raise ParamError(f"unknown parameter '{dotted}'")


def _build(data: dict[str, Any]) -> HandParams:
    """Construct validated dataclasses, prefixing error messages with the field path."""
    try:
        motor = MotorParams(**data.pop("motor"))
    except ParamError as exc:
        raise ParamError(f"motor.{exc}") from None
    fingers = []
    for i, entry in enumerate(data.pop("fingers")):
        try:
            fingers.append(FingerParams(**entry))
        except ParamError as exc:
            raise ParamError(f"fingers[{i}].{exc}") from None
    return HandParams(motor=motor, fingers=tuple(fingers), **data)


def hands_dir() -> Path:
    """The packaged hands, ``NAME.toml`` each."""
    return Path(str(resources.files("qddhand.hand_model.hands")))


def packaged_hands() -> list[str]:
    """The names of the packaged hands, sorted."""
    return sorted(p.stem for p in hands_dir().glob("*.toml"))


def hand_path(name_or_path: str | os.PathLike[str]) -> Path:
    """The file of a packaged hand's name (``three_finger``), else the path itself: a name
    has no ``/`` and no ``.toml`` suffix."""
    text = os.fspath(name_or_path)
    if "/" in text or text.endswith(".toml"):
        return Path(text)
    path = hands_dir() / f"{text}.toml"
    if not path.is_file():
        raise ParamError(f"unknown hand {text!r} (packaged: {', '.join(packaged_hands())})")
    return path


def params_from_table(table: Mapping[str, Any]) -> HandParams:
    """Defaults overlaid with a nested table like a parameter file's (e.g. a recording's
    ``hand_params`` record, whose ``fingers`` list sets the finger count)."""
    data = DEFAULT_PARAMS.to_dict()
    _merge(data, table, "")
    return _build(data)


def load_params(
    path: str | os.PathLike[str] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> HandParams:
    """Defaults, then the TOML file at `path` or the packaged hand of that name (tables
    mirror the dataclasses; `[[fingers]]` holds 1 to MAX_FINGERS finger tables, the hand's
    fingers: table i is merged onto the default hand's finger i, or onto finger 0's defaults
    beyond the second), then flat dotted `overrides` (``fingers.2.link1_m``).
    Raises ParamError naming the field on unknown keys, wrong types and invalid values."""
    data = DEFAULT_PARAMS.to_dict()
    if path is not None:
        file = hand_path(path)
        try:
            with open(file, "rb") as f:
                table = tomllib.load(f)
        except OSError as exc:
            raise ParamError(f"{file}: cannot read: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ParamError(f"{file}: invalid TOML: {exc}") from None
        _merge(data, table, "")
    for dotted, value in (overrides or {}).items():
        _apply_override(data, dotted, value)
    return _build(data)
