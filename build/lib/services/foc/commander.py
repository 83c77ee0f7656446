"""SimpleFOC's Commander on a serial line: the subset the foc bridge speaks (pure).

docs/serial_protocol.md is the contract; this module is its code on both ends: the
commands the bridge sends (one Commander motor ID per motor), the board's replies and
monitor lines, and a byte-stream tokenizer that refuses what is not a valid line instead of
guessing. Commands end with LF (the Commander's ``eol``); the board's ``println`` ends its
lines with CR LF. Currents on the wire are A in commands, mA in the monitor (SimpleFOC's
``FOCMotor::monitor`` prints ``current.q * 1000``); velocities rad/s, angles rad.
"""

from __future__ import annotations

import dataclasses
import math
import re

#: Commander motor IDs of a board's two motors (``command.add('A', onMotorA)``).
MOTOR_IDS = ("A", "B")
#: Each motor's ``monitor_start_char`` and ``monitor_end_char``: whose line it is, and whole.
MONITOR_CHARS = ("a", "b")
#: SimpleFOC's 7-bit monitor map (target, Vq, Vd, Cq, Cd, velocity, angle): target, Cq, Cd,
#: velocity, angle. Five fields: a reset board's default map (target, Vq, velocity, angle)
#: has four, so its lines cannot pass for these.
MONITOR_BITS = "1001111"
MONITOR_FIELDS = MONITOR_BITS.count("1")
#: SimpleFOC's default monitor decimals; 1e-4 rad is under half an encoder count at 16384 CPR.
MONITOR_DECIMALS = 4
#: SimpleFOC's Commander ``decimal_places`` default (replies to a set command echo it so).
REPLY_DECIMALS = 3
#: Longest token accepted, bytes (a monitor line is at most ~60).
MAX_TOKEN = 128
#: The binary telemetry option's Commander command: a stock ``command.scalar`` on a float
#: the sketch reads (1: frames instead of monitor lines; docs/serial_protocol.md §6).
TELEMETRY_ID = "T"
#: The line SimpleFOC's debug output prints when a motor starts (``MOT: Init`` before 2.3).
BOOT = re.compile(rb"MOT: ?Init")
_NUMBER = re.compile(rb"-?\d{1,7}\.\d{1,6}")  # Arduino print(float, decimals)


class Refused(ValueError):
    """A token of the board's output that is not what the protocol allows (counted)."""


@dataclasses.dataclass(frozen=True)
class MotorSample:
    """One motor's monitor line (or binary record), in SI units."""

    target_a: float
    i_q_a: float
    i_d_a: float
    velocity_rad_s: float
    angle_rad: float


@dataclasses.dataclass(frozen=True)
class BoardSample:
    """Both motors of one monitor instant (motor A's line, then motor B's)."""

    motors: tuple[MotorSample, MotorSample]


# -- commands (host -> board) -------------------------------------------------------------


def line(text: str) -> bytes:
    """One Commander command; ASCII, LF-terminated, within the Commander's 20-byte buffer
    (``MAX_COMMAND_LENGTH``, the LF included; one byte spare)."""
    data = text.encode("ascii") + b"\n"
    if len(data) > 19:
        raise ValueError(f"command {text!r} overflows the Commander's 20-byte buffer")
    return data


def target(currents_a: tuple[float, float]) -> bytes:
    """Both motors' torque-mode target: the q-axis current, A (``A0.1234`` ``B-0.5``)."""
    for i in currents_a:
        if not math.isfinite(i):
            raise ValueError(f"target current must be finite (got {i})")
    return b"".join(
        line(f"{m}{i:.{MONITOR_DECIMALS}f}") for m, i in zip(MOTOR_IDS, currents_a, strict=True)
    )


def enable(on: bool) -> bytes:
    """Enable (``AE1``) or disable (``AE0``) both motors' drivers."""
    return b"".join(line(f"{m}E{int(on)}") for m in MOTOR_IDS)


def stop() -> bytes:
    """Zero target and drivers off: what the bridge sends when it stops or faults."""
    return target((0.0, 0.0)) + enable(False)


@dataclasses.dataclass(frozen=True)
class ConfigStep:
    """One configuration command and the board's machine-readable reply ('' for none)."""

    command: str
    reply: str


def configuration(current_limit_a: float, downsample: int, binary: bool) -> list[ConfigStep]:
    """The configuration batch the bridge sends at start and after a board reset: machine
    readable replies, both motors disabled in torque mode with FOC current control, the
    current limit, zero target, the monitor map, downsample and decimals; then (binary) the
    telemetry frames on; last, verbose off so nothing but the stream comes back."""
    lim = f"{current_limit_a:.{REPLY_DECIMALS}f}"
    steps = [ConfigStep("@3", "@machine")]
    for m in MOTOR_IDS:
        steps += [
            ConfigStep(f"{m}E0", f"{m}E0"),
            ConfigStep(f"{m}C0", f"{m}Ctorque"),
            ConfigStep(f"{m}T2", f"{m}Tfoc curr"),
            ConfigStep(f"{m}LC{lim}", f"{m}LC{lim}"),
            ConfigStep(f"{m}0", f"{m}{0:.{REPLY_DECIMALS}f}"),
            ConfigStep(f"{m}MS{MONITOR_BITS}", f"{m}MS{MONITOR_BITS}"),
            ConfigStep(f"{m}MD{downsample}", f"{m}MD{downsample}"),
            ConfigStep(f"{m}M#{MONITOR_DECIMALS}", f"{m}M{MONITOR_DECIMALS}"),
        ]
    if binary:
        steps.append(ConfigStep(f"{TELEMETRY_ID}1", f"{TELEMETRY_ID}{1:.{REPLY_DECIMALS}f}"))
    steps.append(ConfigStep("@0", ""))
    return steps


def batch(steps: list[ConfigStep]) -> bytes:
    """The steps as one write; a leading LF ends whatever partial command the board holds."""
    return b"\n" + b"".join(line(s.command) for s in steps)


# -- the board's output (board -> host) ---------------------------------------------------


def format_monitor(motor: int, values, decimals: int = MONITOR_DECIMALS) -> bytes:
    """A monitor line as ``FOCMotor::monitor`` prints it: the values tab-separated between
    motor ``motor``'s start and end character, CR LF."""
    c = MONITOR_CHARS[motor]
    return f"{c}{chr(9).join(f'{v:.{decimals}f}' for v in values)}{c}\r\n".encode("ascii")


def monitor_line(motor: int, s: MotorSample) -> bytes:
    """Motor ``motor``'s monitor line of :data:`MONITOR_BITS` (currents in mA)."""
    values = (s.target_a, s.i_q_a * 1000.0, s.i_d_a * 1000.0, s.velocity_rad_s, s.angle_rad)
    return format_monitor(motor, values)


def parse_monitor(token: bytes) -> tuple[int, MotorSample]:
    """(motor index, sample) of one monitor line (CR LF removed); :class:`Refused` else."""
    if len(token) < 2 or token[:1] not in _CHARS:
        raise Refused(f"not a monitor line: {_show(token)}")
    if token[-1:] != token[:1]:
        raise Refused(f"monitor line without its end character (partial?): {_show(token)}")
    fields = token[1:-1].split(b"\t")
    if len(fields) != MONITOR_FIELDS:
        raise Refused(f"monitor line of {len(fields)} fields, expected {MONITOR_FIELDS}")
    for f in fields:
        if not _NUMBER.fullmatch(f):
            raise Refused(f"bad number {_show(f)} in a monitor line")
    t, q_ma, d_ma, v, a = (float(f) for f in fields)
    return _CHARS.index(token[:1]), MotorSample(t, q_ma * 1e-3, d_ma * 1e-3, v, a)


_CHARS = tuple(c.encode() for c in MONITOR_CHARS)


def _show(b: bytes, n: int = 24) -> str:
    """A token as a short printable excerpt, for a refusal's reason."""
    return repr(b[:n].decode("ascii", "replace")) + ("..." if len(b) > n else "")


class Tokens:
    """A byte stream cut at delimiters, one token at a time (the delimiter may change
    between tokens: ASCII lines end at LF or NUL, binary frames at NUL only). A token
    longer than :data:`MAX_TOKEN` is refused once and skipped to its delimiter."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.skipping = False

    def feed(self, data: bytes) -> None:
        self.buf += data

    def next(self, delimiters: bytes) -> bytes | None:
        """The next complete token without its delimiter (CR stripped at the end of an
        ASCII line; empty tokens skipped), None when there is none yet."""
        while True:
            ends = [i for i in (self.buf.find(d) for d in delimiters) if i >= 0]
            if not ends:
                if len(self.buf) > MAX_TOKEN and not self.skipping:
                    self.buf.clear()
                    self.skipping = True
                    raise Refused(f"token longer than {MAX_TOKEN} bytes")
                if self.skipping:
                    self.buf.clear()
                return None
            end = min(ends)
            token, delim = bytes(self.buf[:end]), self.buf[end]
            del self.buf[: end + 1]
            if self.skipping:
                self.skipping = False
                continue
            if delim == 0x0A:
                token = token.removesuffix(b"\r")
            if token:
                if len(token) > MAX_TOKEN:
                    raise Refused(f"token longer than {MAX_TOKEN} bytes")
                return token


class Pairing:
    """Motor A's line then motor B's make one :class:`BoardSample` (a line of motor A
    replaces an unpaired one: a B line was lost)."""

    def __init__(self) -> None:
        self.first: MotorSample | None = None

    def add(self, motor: int, s: MotorSample) -> BoardSample | None:
        if motor == 0:
            self.first = s
            return None
        first, self.first = self.first, None
        return BoardSample((first, s)) if first is not None else None
