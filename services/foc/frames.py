"""The binary telemetry option: COBS-framed records with a CRC-16 (pure).

docs/serial_protocol.md §6. One frame per monitor instant carries both motors: kind, a
sequence number, per motor angle and velocity (float32) and the target, i_q and i_d
(int16, mA); then CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of all that, little-endian.
The frame is COBS-encoded (no zero byte inside) and ends with one zero byte: 34 bytes on
the wire, against ~100 for the two ASCII monitor lines.
"""

from __future__ import annotations

import math
import struct

from qddhand.services.foc.commander import BoardSample, MotorSample, Refused

KIND = 0x54  # 'T': a telemetry record
_HEAD = struct.Struct("<BB")
_MOTOR = struct.Struct("<ffhhh")
_CRC = struct.Struct("<H")
PAYLOAD_BYTES = _HEAD.size + 2 * _MOTOR.size + _CRC.size
#: Bytes on the wire per frame: the payload, COBS' one overhead byte, the delimiter.
WIRE_BYTES = PAYLOAD_BYTES + 2
_MA_MAX = 32767


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else c << 1
        table.append(c & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (the check value of b'123456789' is 0x29B1)."""
    c = 0xFFFF
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ _TABLE[(c >> 8) ^ b]
    return c


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without zero bytes (delimiter not added)."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
            continue
        out.append(b)
        code += 1
        if code == 0xFF:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; :class:`Refused` for a malformed block."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n or 0 in data[i + 1 : end]:
            raise Refused("malformed COBS block")
        out += data[i + 1 : end]
        i = end
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _ma(a: float) -> int:
    return max(-_MA_MAX, min(_MA_MAX, round(a * 1000.0)))


def encode(seq: int, sample: BoardSample) -> bytes:
    """One frame as the board sends it, delimiter included."""
    body = _HEAD.pack(KIND, seq & 0xFF) + b"".join(
        _MOTOR.pack(s.angle_rad, s.velocity_rad_s, _ma(s.target_a), _ma(s.i_q_a), _ma(s.i_d_a))
        for s in sample.motors
    )
    return cobs_encode(body + _CRC.pack(crc16(body))) + b"\0"


def decode(token: bytes) -> tuple[int, BoardSample]:
    """(sequence number, sample) of one frame (delimiter removed); :class:`Refused` else."""
    raw = cobs_decode(token)
    if len(raw) != PAYLOAD_BYTES:
        raise Refused(f"frame of {len(raw)} bytes, expected {PAYLOAD_BYTES}")
    body, (crc,) = raw[: -_CRC.size], _CRC.unpack(raw[-_CRC.size :])
    if crc16(body) != crc:
        raise Refused("frame CRC mismatch")
    kind, seq = _HEAD.unpack_from(body)
    if kind != KIND:
        raise Refused(f"frame of kind {kind:#04x}, expected {KIND:#04x}")
    motors = []
    for off in (_HEAD.size, _HEAD.size + _MOTOR.size):
        angle, vel, t, q, d = _MOTOR.unpack_from(body, off)
        if not (math.isfinite(angle) and math.isfinite(vel)):
            raise Refused("frame with a non-finite angle or velocity")
        motors.append(MotorSample(t * 1e-3, q * 1e-3, d * 1e-3, vel, angle))
    return seq, BoardSample((motors[0], motors[1]))
