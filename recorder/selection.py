"""The part of a recording a user asks for: keys by include/exclude globs and a time window.

Globs are ``fnmatch`` patterns on the whole key (``*`` also matches ``/``), e.g.
``hand/*/finger/*/encoder`` or ``*/health/*``; times are seconds of session time
(:meth:`~qddhand.recorder.reader.Recording.session_s`: control time in lockstep, seconds since the
session's start in realtime), the window is ``[start_s, end_s)``.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
from collections.abc import Iterable, Sequence

from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import Recording


def split_globs(specs: str | Sequence[str] | None, option: str = "--keys") -> tuple[str, ...]:
    """``"a/*,b/**"`` or a list of such strings -> the globs; () for None, RecordingError
    when given but holding none."""
    if specs is None:
        return ()
    parts = [specs] if isinstance(specs, str) else list(specs)
    globs = tuple(g.strip() for p in parts for g in p.split(",") if g.strip())
    if not globs:
        raise RecordingError(
            f"{option} {','.join(parts)!r}: give at least one glob, e.g. '*/truth'"
        )
    return globs


@dataclasses.dataclass(frozen=True)
class Selection:
    """Keys matching any of ``keys`` (every key when empty) and none of ``exclude``, with
    log time in the window ``[start_s, end_s)`` of session time (open ends when None)."""

    keys: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    start_s: float | None = None
    end_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("start_s", "end_s"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise RecordingError(f"--{name[:-2]} must be a finite number of seconds")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise RecordingError(f"--end {self.end_s:g} s must be after --start {self.start_s:g} s")

    def wants(self, key: str) -> bool:
        def hit(globs: Iterable[str]) -> bool:
            return any(fnmatch.fnmatchcase(key, g) for g in globs)

        return (not self.keys or hit(self.keys)) and not hit(self.exclude)

    def topics(self, rec: Recording) -> list[str]:
        """The selected keys of ``rec`` (liveliness never); RecordingError when none."""
        every = [k for k in rec.channels if "/alive/" not in k]
        wanted = [k for k in every if self.wants(k)]
        if not wanted:
            how = " ".join(
                f"{opt} {','.join(g)!r}"
                for opt, g in (("--keys", self.keys), ("--exclude", self.exclude))
                if g
            )
            known = ", ".join(sorted(every)) or "(none)"
            if not every or not how:
                raise RecordingError(f"{rec.path} has no channel to read")
            raise RecordingError(f"{how} leaves no channel of {rec.path} (channels: {known})")
        return wanted

    def window_ns(self, rec: Recording) -> tuple[int | None, int | None]:
        """The window as log times of ``rec``; RecordingError when it holds no message."""
        start = None if self.start_s is None else rec.log_ns(self.start_s)
        end = None if self.end_s is None else rec.log_ns(self.end_s)
        first, last = rec.session_s(rec.start_ns), rec.session_s(rec.end_ns)
        if rec.message_count and (
            (start is not None and start > rec.end_ns) or (end is not None and end <= rec.start_ns)
        ):
            raise RecordingError(
                f"the window [{_s(self.start_s)}, {_s(self.end_s)}) s holds no message of "
                f"{rec.path}: its messages span {first:.3f} .. {last:.3f} s"
            )
        return start, end


def span_ns(rec: Recording, start_ns: int | None, end_ns: int | None) -> tuple[int, int]:
    """(first log time, length >= 1) of the part of ``rec`` inside a window (progress lines)."""
    first = rec.start_ns if start_ns is None else max(start_ns, rec.start_ns)
    return first, max((rec.end_ns if end_ns is None else min(end_ns, rec.end_ns)) - first, 1)


def _s(v: float | None) -> str:
    return "" if v is None else f"{v:g}"
