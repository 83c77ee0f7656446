"""The serial link's budget: bytes per second each way against what a baud rate carries (pure).

A UART at 8N1 moves baud / 10 bytes per second in each direction (full duplex). Board to
host: one reading (both motors) per monitor instant; host to board: one target line per
motor per command. Worst-case sizes: every value at its widest (docs/serial_protocol.md §5).
"""

from __future__ import annotations

import dataclasses

from qddhand.services.foc import commander, frames

BAUDS = (115200, 921600, 2000000)
MODES = ("ascii", "binary")
#: The widest values a monitor line is sized with: the velocity and the multi-turn angle.
WIDEST_VELOCITY_RAD_S = -999.9999
WIDEST_ANGLE_RAD = -999.9999


def capacity_bps(baud: int) -> float:
    """Bytes per second one direction of an 8N1 line carries."""
    return baud / 10.0


@dataclasses.dataclass(frozen=True)
class Budget:
    """One board's traffic: ``up``, board to host; ``down``, host to board (bytes)."""

    mode: str
    reading_hz: float
    command_hz: float
    up_bytes: int  # per reading
    down_bytes: int  # per command

    @property
    def up_bps(self) -> float:
        return self.up_bytes * self.reading_hz

    @property
    def down_bps(self) -> float:
        return self.down_bytes * self.command_hz

    def load(self, baud: int) -> float:
        """The busier direction's share of the line (1.0: full)."""
        return max(self.up_bps, self.down_bps) / capacity_bps(baud)


def reading_bytes(mode: str, current_limit_a: float) -> int:
    """Worst-case bytes of one reading on the wire (both motors)."""
    if mode == "binary":
        return frames.WIRE_BYTES
    lim = -abs(current_limit_a)
    widest = commander.MotorSample(lim, lim, lim, WIDEST_VELOCITY_RAD_S, WIDEST_ANGLE_RAD)
    return sum(len(commander.monitor_line(i, widest)) for i in range(2))


def command_bytes(current_limit_a: float) -> int:
    """Worst-case bytes of one command (both motors' target lines; the same in both modes)."""
    return len(commander.target((-abs(current_limit_a),) * 2))


def budget(mode: str, current_limit_a: float, reading_hz: float, command_hz: float) -> Budget:
    return Budget(
        mode,
        reading_hz,
        command_hz,
        reading_bytes(mode, current_limit_a),
        command_bytes(current_limit_a),
    )
