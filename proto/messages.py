"""Every message type of the wire contract (docs/design.md §2), declared once.

Units are in field names; ``tick`` is the control tick (1 ms FOC period by default) and
``t_ns`` the control time in nanoseconds (tick * dt in lockstep, the sender's monotonic clock
in realtime). Fields named ``wall_*`` are wall-clock readings and are left out of digests.
"""

from __future__ import annotations

import enum
from typing import Any

from qddhand.proto.fields import Array, Bool, Float, Int, Nested, Str, StrMap, vec
from qddhand.proto.message import T_NS, TICK, field, message, record

#: The most fingers a hand may have (hand_model.params.MAX_FINGERS, which proto may not import;
#: a test checks that the two agree).
MAX_FINGERS = 4
FINGER = Int(0, MAX_FINGERS - 1)
#: A finger index or -1 for none / every finger.
FINGER_OR_NONE = Int(-1, MAX_FINGERS - 1)
NAME = Str(64)
#: Bound on every physical quantity: refuses absurd values that are finite.
PHYS = 1e9


def per_finger(item: Any) -> Array:
    """One row per finger of the hand: 1 to MAX_FINGERS items (a message's ``rows``)."""
    return Array(item, min_len=1, max_len=MAX_FINGERS)


#: A per-finger pair (x, y), (q1, q2), (theta1, theta2), ...
PAIRS = per_finger(vec(2, PHYS))


class Status(enum.IntFlag):
    """Bits of ``EncoderReading.status`` (a plain int on the wire)."""

    OK = 0
    CMD_CLAMPED = 1  # the last command exceeded the current limit and was clamped
    CMD_REJECTED = 2  # a malformed command was refused since the last reading
    WATCHDOG = 4  # command watchdog tripped: torque forced to zero until re-armed
    VOLTAGE_SAT = 8  # the current loop hit the bus voltage limit during the tick
    DERATED = 16  # the thermal model derates the current limit (winding too hot)
    LINK_DOWN = 32  # foc bridge: no configured board on its serial line; not a measurement
    DISARMED = 64  # foc bridge: motors off until a command with ``arm`` (start, link fault)


class EventKind(enum.StrEnum):
    """Values of ``Event.kind`` (a plain string on the wire)."""

    TASK_START = "task_start"  # coordinator: a task (re)started; its first command re-arms
    PHASE = "phase"  # coordinator: the task's phase changed, detail "old -> new"
    CONTROL = "control"  # coordinator: a live control request was accepted
    FAULT = "fault"  # coordinator: safety stop (a finger's readings stale or gone); foc
    # bridge: its board's serial line lost, the board silent or reset (motors off)
    LINK_UP = "link_up"  # foc bridge: its board answers again, configured; off until armed
    STOP = "stop"  # coordinator: the session is over, zero torque
    WATCHDOG = "watchdog"  # foc: no command in time; physics: a finger's torque expired
    REARMED = "rearmed"  # foc: a command with ``arm`` cleared the latch (watchdog, disarmed)
    GAP = "gap"  # recorder: messages their senders counted never reached it (recorder.losses)


@message("rotor", version=2, rows=("angle_rad", "velocity_rad_s"))
class RotorState:
    """physics -> every foc: true rotor angle and velocity of every finger's two motors at
    tick k, row = finger (v2: one message per hand and tick; v1 had one per finger)."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    angle_rad: tuple = field(PAIRS, "rotor angles (q1, q2) per finger (multi-turn)")
    velocity_rad_s: tuple = field(PAIRS, "rotor velocities per finger")


@message("encoder", version=2)
class EncoderReading:
    """foc -> coordinator and physics: the board's report of tick k. The coordinator reads
    what the board measures (counts, velocity, currents, temperature, status), all it sees;
    physics reads ``applied_torque_nm``, the torque the motors produce over [k, k+1) (a real
    board's bridge reports its estimate kt * i_q there). One message per finger and tick
    (v2; v1 had the torque in a separate ``applied`` message)."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    finger: int = field(FINGER, "finger index")
    counts: tuple[int, int] = field(Array(Int(), length=2), "multi-turn encoder counts")
    velocity_rad_s: tuple[float, float] = field(vec(2, PHYS), "filtered velocity estimate")
    i_q_a: tuple[float, float] = field(vec(2, PHYS), "measured q-axis current")
    i_d_a: tuple[float, float] = field(vec(2, PHYS), "measured d-axis current")
    bus_current_a: float = field(Float(PHYS), "board's mean DC bus current over the last tick")
    winding_temp_c: tuple[float, float] = field(vec(2, PHYS), "thermal-model winding estimate")
    status: int = field(Int(0, 2**31), "STATUS_* bits")
    applied_torque_nm: tuple[float, float] = field(
        vec(2, PHYS), "mean electromagnetic torque of both motors over [k, k+1), physics' input"
    )


@message("command", version=1)
class TorqueCommand:
    """coordinator -> foc: motor-shaft torque setpoints computed at tick k (act from k+1)."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    finger: int = field(FINGER, "finger index")
    torque_nm: tuple[float, float] = field(vec(2, PHYS), "motor torque setpoints")
    arm: bool = field(Bool(), "clears a latched watchdog fault (first command of a task)")


@record
class ObjectState:
    """Ground-truth pose and contact load of one scenario object."""

    name: str = field(NAME)
    position_m: tuple[float, float, float] = field(vec(3, PHYS), "world position")
    orientation_xyzw: tuple[float, float, float, float] = field(vec(4, 2.0), "quaternion")
    contact_force_n: float = field(Float(PHYS), "normal force from the hand on it")


@message(
    "truth",
    version=1,
    max_bytes=65536,
    rows=("fingertip_m", "joint_angle_rad", "finger_contact_force_n"),
)
class GroundTruth:
    """physics -> recorder only: the simulated world's truth. The coordinator never reads it."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    wrist_position_m: tuple[float, float, float] = field(vec(3, PHYS), "palm centre, world")
    fingertip_m: tuple = field(PAIRS, "fingertip (x, y) per finger, in the finger's plane")
    joint_angle_rad: tuple = field(PAIRS, "(theta1, theta2) per finger")
    scale_force_n: float = field(Float(PHYS), "normal force on the scale object(s)")
    finger_contact_force_n: tuple = field(per_finger(Float(PHYS)), "contact load per finger")
    objects: tuple = field(Array(Nested(ObjectState), max_len=32), "scenario objects")


@message("state", version=1, rows=("space", "x_m", "x_d_m", "k", "b", "theta_rad", "tau_nm"))
class CoordinatorState:
    """coordinator: task, phase and each finger's impedance state at an impedance tick."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    task: str = field(NAME, "task name")
    phase: str = field(NAME, "task phase")
    space: tuple = field(per_finger(Str(16, ("cartesian", "joint"))), "per finger")
    x_m: tuple = field(PAIRS, "fingertip estimate from encoders, in the finger's plane")
    x_d_m: tuple = field(PAIRS, "desired fingertip (cartesian) / FK(theta_d)")
    k: tuple = field(PAIRS, "stiffness diagonal: N/m (cartesian) or N*m/rad (joint)")
    b: tuple = field(PAIRS, "damping diagonal: N*s/m or N*m*s/rad")
    theta_rad: tuple = field(PAIRS, "joint angles from encoders")
    tau_nm: tuple = field(PAIRS, "motor torque commands")


@message("event", version=1)
class Event:
    """Any service: something happened (task start, phase change, contact, fault, ...)."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    source: str = field(NAME, "service name")
    kind: str = field(NAME, "event kind, e.g. phase, contact, fault, watchdog")
    finger: int = field(FINGER_OR_NONE, "finger concerned, -1 for none")
    detail: str = field(Str(1024), "human-readable detail")


@message("health", version=3)
class Health:
    """Any service, a few times a second: how its loop is doing and what it costs.

    Input ages (realtime; zeros in lockstep, where every input is the tick's own) are the
    time an input is used minus its t_ns: foc's command, the coordinator's encoder
    readings, physics' encoder readings (applied torques)."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    service: str = field(NAME)
    state: str = field(NAME, "e.g. starting, running, stopping, fault")
    loop_hz: float = field(Float(PHYS), "measured loop iterations per wall second")
    period_p50_us: float = field(Float(PHYS), "loop period median over the window")
    period_p99_us: float = field(Float(PHYS))
    period_max_us: float = field(Float(PHYS))
    deadline_misses: int = field(Int(0), "loops that overran their deadline (total)")
    rejected: int = field(Int(0), "malformed or invalid messages refused (total)")
    queue_drops: int = field(Int(0), "receive-queue drops (total)")
    input_age_p50_us: float = field(Float(PHYS), "age of the inputs used, median over a window")
    input_age_p99_us: float = field(Float(PHYS))
    input_age_max_us: float = field(Float(PHYS))
    rejected_stale: int = field(Int(0), "well-formed, refused: stale or future t_ns (in rejected)")
    sent: dict = field(StrMap(Int(0)), "messages published per stream (total)")
    wall_ns: int = field(T_NS, "wall clock at publication")
    cpu_s: float = field(Float(PHYS), "process CPU time, user + system, all threads (total)")
    cpu_pct: float = field(Float(PHYS), "CPU use since the last health message, % of one core")


@message("verdict", version=1)
class Verdict:
    """physics at the end of a scenario: the success criterion evaluated on ground truth."""

    tick: int = field(TICK)
    t_ns: int = field(T_NS)
    scenario: str = field(NAME)
    passed: bool = field(Bool())
    reason: str = field(Str(1024))
    metrics: dict = field(StrMap(Float(PHYS)), "named figures, units in the names")


@message("control", version=1)
class ControlRequest:
    """operator -> coordinator (query payload): change the task or impedance live.

    ``op``: ``set_task`` (task = name, params = task parameters; an empty name restarts the
    scenario's own task, params overriding its numbers), ``set_gains`` (finger,
    params with k_x/k_y/b_x/b_y or k1/k2/b1/b2), ``set_target`` (finger, params x_m/y_m: a
    Cartesian hold task's fingertip target in the finger's plane, reached by its ramp) or
    ``stop`` (zero torque on every finger).
    """

    tick: int = field(TICK, "0: as soon as possible")
    t_ns: int = field(T_NS)
    op: str = field(Str(16, ("set_task", "set_gains", "stop", "set_target")))
    task: str = field(NAME)
    finger: int = field(FINGER_OR_NONE, "-1: every finger")
    params: dict = field(StrMap(Float(PHYS)))


@message("control_reply", version=1)
class ControlReply:
    """coordinator -> operator: whether a ControlRequest was accepted, and why not."""

    tick: int = field(TICK, "tick at which the change takes effect")
    t_ns: int = field(T_NS)
    accepted: bool = field(Bool())
    reason: str = field(Str(1024))


@message("episode", version=1)
class EpisodeRequest:
    """env -> every service of an episode stack (``hand/{id}/episode``): run episode
    ``episode`` as a fresh session under hand id ``{id}-e{episode}`` with ``seed``, recorded
    to ``record_path`` ("": not recorded); ``abort``: end that episode's session now
    (docs/design.md §3.5)."""

    tick: int = field(TICK, "0")
    t_ns: int = field(T_NS, "0")
    episode: int = field(Int(0, 2**31 - 1), "episode number, from 0")
    seed: int = field(Int(0, 2**63 - 1), "the scenario's seed for this episode")
    record_path: str = field(Str(4096), "MCAP path of this episode's recording, or empty")
    abort: bool = field(Bool(), "end the episode's session instead of starting it")


ALL_MESSAGES = (
    RotorState,
    EncoderReading,
    TorqueCommand,
    GroundTruth,
    CoordinatorState,
    Event,
    Health,
    Verdict,
    ControlRequest,
    ControlReply,
    EpisodeRequest,
)
