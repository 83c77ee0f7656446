"""Giving freed heap memory back to the operating system.

A queue that filled during a backlog (the recorder's: each queued Zenoh sample holds its
receive buffer, about 9 KiB, docs/design.md §9) is freed once drained, but glibc keeps the
freed pages in its arenas: the process's RSS stays at its high-water mark for the rest of
the session (measured in a 37-minute soak: the recorder stepped from 66 to 146 MiB at a
one-second backlog and stayed there). ``malloc_trim(0)`` returns them.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _trim():
    """glibc's ``malloc_trim``, or None (another C library: nothing to do)."""
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None


def release_free_memory() -> None:
    """Return the heap's free pages to the operating system (glibc; elsewhere a no-op)."""
    trim = _trim()
    if trim is not None:
        trim(0)
