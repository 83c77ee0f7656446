"""A ``\\r`` progress line on a terminal for the long recording tools."""

from __future__ import annotations

import time
from typing import TextIO

PERIOD_S = 0.2


def wanted(progress: bool | None, stream: TextIO) -> bool:
    """``progress`` itself, or for None: whether ``stream`` is a terminal."""
    if progress is None:
        return bool(getattr(stream, "isatty", lambda: False)())
    return progress


class Progress:
    """``LABEL  42.0%  DETAIL`` rewritten in place at most every PERIOD_S (None: silent)."""

    def __init__(self, stream: TextIO | None, label: str) -> None:
        self.stream = stream
        self.label = label
        self.last = 0.0
        self.width = 0

    def update(self, fraction: float, detail: str = "", force: bool = False) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        if not force and now - self.last < PERIOD_S:
            return
        self.last = now
        line = f"{self.label} {100.0 * min(max(fraction, 0.0), 1.0):5.1f}%  {detail}".rstrip()
        self.width = max(self.width, len(line))
        self.stream.write("\r" + line.ljust(self.width))
        self.stream.flush()

    def end(self) -> None:
        if self.stream is not None and self.width:
            self.stream.write("\n")
            self.stream.flush()
