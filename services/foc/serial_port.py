"""The bridge's serial port: pyserial opens and configures it, the loop reads and writes its
file descriptor without blocking.

Opened exclusively (``flock``: a second bridge on the same board is refused as busy), 8N1
at the given baud, with DTR and RTS de-asserted (an ESP32 dev board's auto-reset circuit
resets the chip when they toggle), input flushed. pyserial 3.5's own non-blocking
``write`` spins on a full buffer, so the loop uses the descriptor, with VMIN 1 (pyserial's
VMIN 0 makes an empty non-blocking read look like end of file): a read that finds the
line hung up (EOF: a pseudo-terminal whose other end closed, an unplugged USB adapter) or
fails raises :class:`LinkLost`; a write the kernel cannot take yet waits in a backlog (a
command is never cut: a cut target line would be a different number).
"""

from __future__ import annotations

import contextlib
import errno
import os
import termios

import serial

from qddhand.services.errors import ServiceError

#: A backlog this long means the board reads nothing: the link is treated as lost.
MAX_BACKLOG = 4096


class LinkLost(Exception):
    """The port failed while open (the board is gone)."""


class SerialPort:
    """One serial port; ``rx_bytes``/``tx_bytes`` count the traffic (health)."""

    def __init__(self, path: str, baud: int) -> None:
        self.path, self.baud = path, baud
        self.ser: serial.Serial | None = None
        self.backlog = bytearray()
        self.rx_bytes = self.tx_bytes = 0

    @property
    def is_open(self) -> bool:
        return self.ser is not None

    def open(self) -> None:
        """Open the port; ServiceError saying why not (missing, busy, not permitted)."""
        ser = serial.Serial()
        ser.port, ser.baudrate, ser.timeout = self.path, self.baud, 0
        ser.exclusive, ser.dtr, ser.rts = True, False, False
        try:
            ser.open()
            attrs = termios.tcgetattr(ser.fileno())
            attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 1, 0  # empty: EAGAIN, not EOF
            termios.tcsetattr(ser.fileno(), termios.TCSANOW, attrs)
            ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as e:
            ser.close()
            raise ServiceError(_why(self.path, e)) from None
        self.ser = ser
        self.backlog.clear()

    def close(self) -> None:
        if self.ser is not None:
            ser, self.ser = self.ser, None
            with contextlib.suppress(serial.SerialException, OSError):  # already gone
                ser.close()

    def read(self) -> bytes:
        """What has arrived (b'' for nothing); LinkLost when the line is gone."""
        try:
            data = os.read(self.ser.fileno(), 4096)
        except BlockingIOError:
            return b""
        except OSError as e:
            raise LinkLost(f"read failed: {e.strerror}") from None
        if not data:
            raise LinkLost("hung up")
        self.rx_bytes += len(data)
        return data

    def write(self, data: bytes = b"") -> None:
        """Queue ``data`` and write what the kernel takes; LinkLost when it cannot."""
        self.backlog += data
        if not self.backlog:
            return
        try:
            n = os.write(self.ser.fileno(), self.backlog)
        except BlockingIOError:
            n = 0
        except OSError as e:
            raise LinkLost(f"write failed: {e.strerror}") from None
        del self.backlog[:n]
        self.tx_bytes += n
        if len(self.backlog) > MAX_BACKLOG:
            raise LinkLost(f"the board reads nothing ({len(self.backlog)} bytes unsent)")


def _why(path: str, e: Exception) -> str:
    code = getattr(e, "errno", None)
    if code == errno.ENOENT:
        return f"serial port {path} does not exist (is the board plugged in? see `ls /dev/tty*`)"
    if code in (errno.EAGAIN, errno.EBUSY):
        return f"serial port {path} is busy: another process holds it (a second bridge?)"
    if code == errno.EACCES:
        return f"serial port {path}: permission denied (join the dialout group)"
    return f"cannot open serial port {path}: {e}"
