"""One finger's motor board (ESP32 + 2 x DRV8302 + 2 encoders), as a pure object.

Per 1 ms tick: quantise both rotor angles at the encoder's CPR (single-turn reading plus a
turn counter, as the firmware does), estimate velocity from counts, then run both motors'
FOC current loops and electrical models in sub-steps across the tick. Torque commands are
clamped to the current limit — derated by each motor's winding thermal model when it runs
hot; the last valid command is kept when one is refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from qddhand.hand_model.encoder import (
    TurnCounter,
    angle_from_counts,
    counts_from_angle,
    single_turn,
)
from qddhand.hand_model.foc import LowPassFilter, MotorDrive
from qddhand.hand_model.params import HandParams
from qddhand.hand_model.thermal import WindingThermalModel
from qddhand.proto import messages as m

#: Velocity-estimate low-pass time constant, s (SimpleFOC's LPF_velocity.Tf idea).
VELOCITY_TF_S = 0.001


def limited(torque_nm: float, limit_nm: float, derate: float) -> tuple[float, int]:
    """A torque command within the limit derated by ``derate`` (1: cool), and the status
    bits that earns (``CMD_CLAMPED``, and ``DERATED`` when the derated limit clamped it)."""
    lim = limit_nm * derate
    if abs(torque_nm) <= lim:
        return torque_nm, 0
    bits = m.Status.CMD_CLAMPED | (m.Status.DERATED if lim < limit_nm else 0)
    return math.copysign(lim, torque_nm), int(bits)


class FocBoard:
    """Two motors of finger ``finger``; every method takes time as an argument."""

    def __init__(self, params: HandParams, finger: int) -> None:
        self.params = params
        self.finger = finger
        self.cpr = params.encoder_cpr
        self.torque_limit_nm = params.motor.torque_limit_nm
        self.substeps = params.motor.foc_substeps
        self.drives = (MotorDrive(params.motor), MotorDrive(params.motor))
        self.turns = (TurnCounter(self.cpr), TurnCounter(self.cpr))
        self.vel_lpf = (LowPassFilter(VELOCITY_TF_S), LowPassFilter(VELOCITY_TF_S))
        self.thermal = (WindingThermalModel(params.motor), WindingThermalModel(params.motor))
        self.reset()

    def reset(self) -> None:
        for d in self.drives:
            d.reset()
        for f in self.vel_lpf:
            f.reset()
        for t in self.thermal:
            t.reset()
        self.counts: list[int] | None = None
        self.velocity = [0.0, 0.0]
        self.torque_cmd = (0.0, 0.0)
        self.status = m.Status.OK

    def read_encoders(self, rotor_angle_rad: Sequence[float], dt_s: float) -> tuple[int, int]:
        """Sample both encoders; returns multi-turn counts and updates the velocity estimate.

        ``dt_s``: the world time since the previous sample, s (as SimpleFOC's
        ``Sensor::getVelocity`` divides by the time between its samples); 0 (the same sample
        again) holds the velocity estimate.

        At power-up the board is homed: the turn counter starts in the turn the rotor is in
        (as after the firmware's index/homing routine); from then on only the single-turn
        reading is used, so wrap-around is handled like the real board.
        """
        raws = [single_turn(counts_from_angle(a, self.cpr), self.cpr) for a in rotor_angle_rad]
        if self.counts is None:
            for i, a in enumerate(rotor_angle_rad):
                self.turns[i].reset(counts_from_angle(a, self.cpr))
            self.counts = [self.turns[i].update(raws[i]) for i in range(2)]
            return (self.counts[0], self.counts[1])
        if dt_s <= 0.0:
            return (self.counts[0], self.counts[1])
        scale = 2.0 * math.pi / self.cpr / dt_s
        for i in range(2):
            c = self.turns[i].update(raws[i])
            self.velocity[i] = self.vel_lpf[i].step((c - self.counts[i]) * scale, dt_s)
            self.counts[i] = c
        return (self.counts[0], self.counts[1])

    def command(self, torque_nm: Sequence[float]) -> None:
        """Accept a (validated, finite) torque command; applied within the (derated) limit."""
        self.torque_cmd = (float(torque_nm[0]), float(torque_nm[1]))
        self._apply()

    def _apply(self) -> None:
        for i, (d, t) in enumerate(zip(self.drives, self.thermal, strict=True)):
            cmd, bits = limited(self.torque_cmd[i], self.torque_limit_nm, t.derate())
            self.status |= bits
            d.set_torque(cmd)

    def refuse(self) -> None:
        """Note a refused command; the last valid one stays in force."""
        self.status |= m.Status.CMD_REJECTED

    def run_tick(
        self, rotor_angle_rad: Sequence[float], rotor_velocity_rad_s: Sequence[float], tick_s: float
    ) -> tuple[float, float]:
        """Run both motors' current loops across one tick; returns the mean EM torques, Nm."""
        assert self.counts is not None, "read_encoders first"
        out = []
        for i in range(2):
            measured = angle_from_counts(self.counts[i], self.cpr)
            d = self.drives[i]
            d.step_tick(
                rotor_angle_rad[i], rotor_velocity_rad_s[i], measured, tick_s, self.substeps
            )
            self.thermal[i].step(d.i_d_a, d.i_q_a, tick_s)
            out.append(d.torque_nm)
        if self.thermal[0].derate() < 1.0 or self.thermal[1].derate() < 1.0:
            self._apply()  # the limit moves with the temperature
        return (out[0], out[1])

    def measurement(self) -> tuple:
        """The currents, temperatures and status bits as of now (the end of the last tick);
        the status bits start afresh."""
        d0, d1 = self.drives
        status, self.status = self.status, m.Status.OK
        return (
            (d0.i_q_a, d1.i_q_a),
            (d0.i_d_a, d1.i_d_a),
            d0.bus_current_a + d1.bus_current_a,
            (self.thermal[0].temperature_c, self.thermal[1].temperature_c),
            status,
        )

    def reading(
        self,
        tick: int,
        t_ns: int,
        applied_torque_nm: tuple[float, float] = (0.0, 0.0),
        measured: tuple | None = None,
    ) -> m.EncoderReading:
        """The board's report of this tick: the counts, ``measured`` (a :meth:`measurement`
        taken before :meth:`run_tick`; default: one now) and the torque the tick applied."""
        assert self.counts is not None, "read_encoders first"
        i_q, i_d, bus, temp, status = measured or self.measurement()
        return m.EncoderReading(
            tick=tick,
            t_ns=t_ns,
            finger=self.finger,
            counts=(self.counts[0], self.counts[1]),
            velocity_rad_s=(self.velocity[0], self.velocity[1]),
            i_q_a=i_q,
            i_d_a=i_d,
            bus_current_a=bus,
            winding_temp_c=temp,
            status=status,
            applied_torque_nm=applied_torque_nm,
        )
