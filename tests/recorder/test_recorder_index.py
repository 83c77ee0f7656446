"""The chunk indexes a recording keeps until its summary (recorder.sink.PackedChunkIndex):
packed, they write the same file byte for byte and cost a long session under a quarter of
the memory (measured: 0.5 KiB a chunk against 2.3 KiB with 25 channels; the recorder
closes a chunk at every 0.5 s flush, 7200 an hour)."""

from __future__ import annotations

import tracemalloc

from qddhand.recorder import writer as writer_module
from qddhand.recorder.writer import McapOut

CHANNELS = 25  # about a two-finger hand's recorded keys


def write(path, chunks: int) -> tuple[bytes, int]:
    """A file of ``chunks`` flushed chunks over CHANNELS channels: (its bytes, the bytes the
    writer held more at the end than after the first chunk)."""
    out = McapOut(path)
    sid = out.schema("s", "jsonschema", b"{}")
    cids = [out.channel(f"hand/h0/k{i}", sid) for i in range(CHANNELS)]
    tracemalloc.start()
    base = 0
    for c in range(chunks):
        for i, cid in enumerate(cids):
            out.message(cid, c * 1000 + i, c * 1000 + i, b"x" * 40)
        out.flush()
        if c == 0:
            base = tracemalloc.get_traced_memory()[0]
    held = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    out.close()
    return path.read_bytes(), held


def test_packed_indexes_write_the_same_file_in_under_a_quarter_of_the_memory(tmp_path, monkeypatch):
    packed, held_packed = write(tmp_path / "packed.mcap", 300)
    monkeypatch.setattr(writer_module, "pack_chunk_indexes", lambda w: None)
    plain, held_plain = write(tmp_path / "plain.mcap", 300)
    assert packed == plain
    per_chunk = held_packed / 299
    assert per_chunk < 600, per_chunk  # the record's bytes (8 per channel) and its object
    assert held_plain > 4 * held_packed, (held_plain, held_packed)
