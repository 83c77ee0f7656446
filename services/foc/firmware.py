"""The board's firmware as the bridge meets it: a stock SimpleFOC sketch (pure).

Two motors on one Commander (IDs :data:`~qddhand.services.foc.commander.MOTOR_IDS`), monitoring on
the same port with each motor's start and end character, a float ``T`` on
``command.scalar`` choosing binary telemetry frames (docs/serial_protocol.md). Modelled on
SimpleFOC 2.4's ``Commander.cpp`` and ``FOCMotor::monitor``, for the subset the bridge uses:
targets, enable, motion and torque control types, limits, monitor settings and gets, the
verbose mode and the decimals; any other motor command answers ``err`` here (a real board
would answer it). Only torque mode with FOC current control drives a motor (any other mode,
or a disabled motor, gives zero torque); Vq and Vd are not modelled (monitored as 0).
A reset prints the ESP32 boot banner and SimpleFOC's debug lines, then the board is deaf
for :data:`BOOT_S` (its setup) and comes back with the sketch's defaults: motors disabled,
target 0, SimpleFOC's default monitor map and downsample, verbose user-friendly.
"""

from __future__ import annotations

import dataclasses
import math
import re

from qddhand.services.foc import commander, frames
from qddhand.services.foc.commander import MOTOR_IDS, BoardSample, MotorSample

BOOT_S = 0.05
#: What a stock ESP32 sketch prints at power-up: the ROM boot loader, then SimpleFOC's
#: debug output of ``motor.init()`` and ``motor.initFOC()`` for each motor (calibration
#: skipped: the sketch sets ``zero_electric_angle`` and ``sensor_direction``).
BANNER = (
    b"ets Jun  8 2016 00:22:57\r\n\r\n"
    b"rst:0x1 (POWERON_RESET),boot:0x13 (SPI_FAST_FLASH_BOOT)\r\n"
    b"mode:DIO, clock div:1\r\nentry 0x400805f0\r\n"
    + b"MOT:Init\r\nMOT:Enable driver.\r\nMOT:Skip dir calib.\r\nMOT:Skip offset calib.\r\n"
    b"MOT:Align current sense.\r\nMOT:Success: 1\r\nMOT:Ready.\r\n" * 2
)
_DEFAULT_MONITOR = 0b1100011  # SimpleFOC: target, Vq, velocity, angle
_DEFAULT_DOWNSAMPLE = 100
_CONTROLLERS = ("torque", "vel", "angle", "vel open", "angle open", "angle nocascade", "custom")
_TORQUE_TYPES = ("volt", "dc curr", "foc curr", "est. curr")
_ATOF = re.compile(r"\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_VERBOSE_NOTHING, _USER_FRIENDLY, _MACHINE = 0, 2, 3


def atof(s: str) -> float:
    """C's ``atof`` on the finite numbers (0.0 when none leads the string)."""
    m = _ATOF.match(s)
    return float(m.group(0)) if m else 0.0


def atoi(s: str) -> int:
    m = re.match(r"\s*[+-]?\d+", s)
    return int(m.group(0)) if m else 0


@dataclasses.dataclass
class MotorState:
    """What the Commander reaches of one ``BLDCMotor``."""

    current_limit_a: float
    enabled: bool = False
    controller: int = 0  # MotionControlType::torque
    torque_controller: int = 2  # TorqueControlType::foc_current
    target: float = 0.0
    voltage_limit_v: float = 12.0
    velocity_limit_rad_s: float = 20.0
    monitor_variables: int = _DEFAULT_MONITOR
    monitor_downsample: int = _DEFAULT_DOWNSAMPLE
    monitor_decimals: int = commander.MONITOR_DECIMALS
    monitor_cnt: int = 0

    def current_a(self) -> float:
        """The q-axis current the FOC loop is told: the target within the current limit,
        in torque mode with FOC current control on an enabled motor; else none."""
        if not (self.enabled and self.controller == 0 and self.torque_controller == 2):
            return 0.0
        return max(-self.current_limit_a, min(self.current_limit_a, self.target))


class Firmware:
    """The sketch of one board; bytes and time in, bytes out."""

    def __init__(self, current_limit_a: float) -> None:
        self.current_limit_a = current_limit_a
        self.reset(-math.inf)

    def reset(self, now_s: float) -> bytes:
        """Power-up (or the reset button) at ``now_s``: the defaults, and the banner."""
        self.motors = [MotorState(self.current_limit_a) for _ in MOTOR_IDS]
        self.verbose = _USER_FRIENDLY
        self.decimal_places = commander.REPLY_DECIMALS
        self.telemetry = 0.0
        self.frame_cnt = 0
        self.seq = 0
        self.rx = bytearray()
        self.booting_until_s = now_s + BOOT_S
        return BANNER

    def currents_a(self) -> tuple[float, float]:
        """Both motors' q-axis current setpoints, A."""
        return (self.motors[0].current_a(), self.motors[1].current_a())

    # -- Commander ----------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> bytes:
        """Bytes from the host; the replies. ``Commander::run``: a command ends at LF or
        CR, and a 20-byte buffer that fills up is dropped."""
        if now_s < self.booting_until_s:
            return b""
        out = []
        for ch in data:
            self.rx.append(ch)
            if ch in (0x0A, 0x0D):
                text = self.rx[:-1].decode("ascii", "replace")
                self.rx.clear()
                out.append(self.run(text))
            elif len(self.rx) >= 20:
                self.rx.clear()
        return b"".join(out)

    def _print(self, *parts: str, uf: str = "", mr: str = "") -> bytes:
        """One reply line: ``mr`` prefix (machine readable), ``uf`` label (user friendly)."""
        if self.verbose == _VERBOSE_NOTHING:
            return b""
        head = mr if self.verbose == _MACHINE else uf if self.verbose == _USER_FRIENDLY else ""
        return (head + "".join(parts) + "\r\n").encode("ascii")

    def _num(self, v: float) -> str:
        return f"{v:.{self.decimal_places}f}"

    def run(self, cmd: str) -> bytes:
        """One command line (without its end of line)."""
        if not cmd:
            return b""
        cid, rest = cmd[0], cmd[1:]
        if cid == "@":
            if rest:
                self.verbose = atoi(rest)
            word = {_VERBOSE_NOTHING: "off!", _MACHINE: "machine"}.get(self.verbose, "on!")
            return self._print(word, uf="Verb:", mr="@")
        if cid == "#":
            if rest:
                self.decimal_places = atoi(rest)
            return self._print(str(self.decimal_places), uf="Decimal:", mr="#")
        if cid == commander.TELEMETRY_ID:
            if rest:
                self.telemetry = atof(rest)
            return self._print(self._num(self.telemetry), mr=cid)
        if cid in MOTOR_IDS:
            return self._motor(self.motors[MOTOR_IDS.index(cid)], cid, rest)
        return b""  # no callback under that ID: the Commander says nothing

    def _motor(self, m: MotorState, mid: str, cmd: str) -> bytes:
        """``Commander::motor`` for the subset modelled."""
        if not cmd or cmd[0].isdigit() or cmd[0] in "+-":
            if not cmd:  # a get: machine readable only
                return self._print(self._num(m.target), mr=mid) if self.verbose == _MACHINE else b""
            m.target = atof(cmd.split(" ", 1)[0])
            return self._print(self._num(m.target), uf="Target: ", mr=mid)
        c, sub = cmd[0], cmd[1:2]
        upper = sub.isupper()
        at = 2 if upper or sub == "#" else 1
        get, value = len(cmd) <= at, atof(cmd[at:])
        mr = mid + c + (sub if upper else "")
        if c == "E":
            if not get:
                m.enabled = bool(value)
            return self._print(str(int(m.enabled)), uf="Status: ", mr=mr)
        if c == "C":
            if upper:  # CD (motion downsample), CT (loop time): not modelled
                return self._print("err", mr=mr)
            if not get and 0 <= value < len(_CONTROLLERS):
                m.controller = int(value)
            return self._print(_CONTROLLERS[m.controller], uf="Motion:", mr=mr)
        if c == "T":
            if not get and 0 <= int(value) < len(_TORQUE_TYPES):
                m.torque_controller = int(value)
            return self._print(_TORQUE_TYPES[m.torque_controller], uf="Torque: ", mr=mr)
        if c == "L" and sub in ("C", "U", "V"):
            name = {"C": "current_limit_a", "U": "voltage_limit_v", "V": "velocity_limit_rad_s"}
            if not get:
                setattr(m, name[sub], value)
            label = {"C": "curr: ", "U": "volt: ", "V": "vel: "}[sub]
            return self._print(self._num(getattr(m, name[sub])), uf="Limits| " + label, mr=mr)
        if c == "M":
            return self._monitor_command(m, sub, get=get, value=value, digits=cmd[at:], mr=mr)
        return self._print("err", mr=mr)

    def _monitor_command(
        self, m: MotorState, sub: str, *, get: bool, value: float, digits: str, mr: str
    ) -> bytes:
        uf = "Monitor | "
        if sub == "D":
            if not get:
                m.monitor_downsample = int(value)
            return self._print(str(m.monitor_downsample), uf=uf + "downsample: ", mr=mr)
        if sub == "#":
            m.monitor_decimals = int(value)  # (SimpleFOC sets it on a get too)
            return self._print(str(m.monitor_decimals), uf=uf + "decimal: ", mr=mr)
        if sub == "C":
            m.monitor_variables = 0
            return self._print("clear", uf=uf, mr=mr)
        if sub == "S":
            if not get:
                m.monitor_variables = 0
                for i, ch in enumerate(digits[:7]):
                    m.monitor_variables |= (ord(ch) - ord("0")) << (6 - i)
                m.monitor_variables &= 0x7F
            bits = "".join(str((m.monitor_variables >> (6 - i)) & 1) for i in range(7))
            return self._print(bits, uf=uf, mr=mr)
        return self._print("err", mr=mr)  # MG (gets): the monitor stream carries the values

    # -- loop() -------------------------------------------------------------------------
    def loop(self, sample: BoardSample, now_s: float) -> bytes:
        """One ``loop()`` after the FOC step: ``motor.monitor()`` for each motor, or one
        telemetry frame, at the monitor downsample; ``sample`` is what the motors measure
        (its targets are replaced by the firmware's own)."""
        if now_s < self.booting_until_s:
            return b""
        motors = [
            dataclasses.replace(s, target_a=m.target)
            for s, m in zip(sample.motors, self.motors, strict=True)
        ]
        if self.telemetry >= 0.5:
            n = self.motors[0].monitor_downsample
            self.frame_cnt += 1
            if n <= 0 or self.frame_cnt < n:
                return b""
            self.frame_cnt = 0
            self.seq = (self.seq + 1) & 0xFF
            return frames.encode(self.seq, BoardSample((motors[0], motors[1])))
        pairs = enumerate(zip(self.motors, motors, strict=True))
        return b"".join(self._monitor(i, m, s) for i, (m, s) in pairs)

    def _monitor(self, i: int, m: MotorState, s: MotorSample) -> bytes:
        """``FOCMotor::monitor``: the selected variables, tab-separated, between the
        motor's start and end character (currents in mA)."""
        if m.monitor_downsample <= 0:
            return b""
        m.monitor_cnt += 1
        if m.monitor_cnt < m.monitor_downsample:
            return b""
        m.monitor_cnt = 0
        q_ma, d_ma = s.i_q_a * 1e3, s.i_d_a * 1e3
        values = (s.target_a, 0.0, 0.0, q_ma, d_ma, s.velocity_rad_s, s.angle_rad)  # Vq, Vd: 0
        picked = [
            v
            for bit, v in zip(range(6, -1, -1), values, strict=True)
            if m.monitor_variables >> bit & 1
        ]
        return commander.format_monitor(i, picked, m.monitor_decimals) if picked else b""
