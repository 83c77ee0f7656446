"""bound_heap: a large block is mapped whatever was freed before (glibc's dynamic mmap
threshold would have moved it into the heap), in a fresh process as the recorder's."""

import subprocess
import sys

import pytest

PROBE = r"""
import ctypes, sys
from qddhand.services.shell import memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "bound":
    memory.bound_heap()
libc.free(libc.malloc(8 << 20))  # mapped, and freed: the dynamic threshold rises to 8 MiB
before = libc.mallinfo2().hblks
block = libc.malloc(256 << 10)  # 256 KiB
print(libc.mallinfo2().hblks - before)  # 1: mapped on its own; 0: carved from the heap
libc.free(block)
"""


def mapped_blocks(mode: str) -> int:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=60, check=True
    )
    return int(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_a_large_block_stays_mapped_after_a_larger_one_was_freed():
    assert mapped_blocks("default") == 0  # glibc's own behaviour: the hole-maker
    assert mapped_blocks("bound") == 1
