"""The heap of a process that receives for hours: bounded, and given back after a backlog.

Two glibc behaviours made a realtime recorder's RSS grow while its live heap stayed flat
(``mallinfo2`` in a 6-minute soak: 7.7 MiB in use throughout, the heap 9 to 31 MiB, the
rest free but not returnable; docs/design.md §9):

- glibc's mmap threshold is dynamic: each freed mmapped block raises it to that block's
  size (up to 32 MiB), so later large buffers (Zenoh's receive batches, the chunk being
  built) come from the heap instead and leave holes between small long-lived objects;
- each thread that allocates gets an arena of its own (up to 8 per core): Zenoh's
  receive threads allocate the samples' buffers, the recorder's thread frees them.

:func:`bound_heap` fixes the threshold at :data:`MMAP_THRESHOLD` (a larger block is mapped
and unmapped whole) and the arenas at :data:`ARENA_MAX`; measured with both, the same soak
kept the heap at 9.6-10.4 MiB (RSS flat at 56-58 MiB between backlogs, which it gave back).
It must run before the threads start (before the bus). And a queue that filled during a
backlog holds many buffers at once; once drained, :func:`release_free_memory`
(``malloc_trim``) returns what they held (a 2 s SIGSTOP: 90 MiB kept without it).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

#: bytes; a block at least this large is mmapped (one Zenoh batch is 64 KiB)
MMAP_THRESHOLD = 64 * 1024
#: malloc arenas at most (the main one and one the other threads share)
ARENA_MAX = 2
_M_MMAP_THRESHOLD, _M_ARENA_MAX = -3, -8  # glibc's mallopt parameters (malloc.h)


@functools.cache
def _libc():
    """glibc's ``mallopt`` and ``malloc_trim``, or None (another C library: nothing to do)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return (libc.mallopt, libc.malloc_trim) if libc is not None else None
    except (OSError, AttributeError):
        return None


def bound_heap() -> None:
    """Fix the mmap threshold and the arena count (glibc; elsewhere a no-op). Call it
    before the process starts its threads."""
    fns = _libc()
    if fns is not None:
        fns[0](_M_MMAP_THRESHOLD, MMAP_THRESHOLD)
        fns[0](_M_ARENA_MAX, ARENA_MAX)


def release_free_memory() -> None:
    """Return the heap's free pages to the operating system (glibc; elsewhere a no-op)."""
    fns = _libc()
    if fns is not None:
        fns[1](0)
