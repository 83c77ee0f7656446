"""A damaged recording: every reading command ends in one error line (RecordingError) that,
for a damaged chunk, names it, its time range and `qddhand recover`; none prints a
traceback, and none reads damaged data as if it were intact (a digest is the original's or
an error). Flipped bytes anywhere in the file and cuts anywhere, from a fixed seed."""

from __future__ import annotations

import contextlib
import random

import pytest
from helpers import run_cli

from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.salvage import recover
from qddhand.recorder.tools import digest

N_FLIPS, N_CUTS = 18, 6
HEAVY = {"export --foxglove", "plot"}  # on every third copy: they cost a second each


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from qddhand import run_scenario

    path = tmp_path_factory.mktemp("damage") / "press.mcap"
    res = run_scenario("press", overrides={"duration_s": 1.5}, record=path, hand_id="dmg0",
                       log_dir=str(path.parent / "logs"))  # fmt: skip
    assert res.code == 0 and res.recording == path, res
    return path


def commands(src, out):
    """Every reading command of FILE, as `qddhand ARGS` (in-process, recorder.cli)."""
    return {
        "info": ["info", src],
        "info --verify": ["info", "--verify", src],
        "digest": ["digest", src],
        "export --csv": ["export", "--csv", out / "csv", src],
        "export --foxglove": ["export", "--foxglove", src, "-o", out / "fox.mcap"],
        "plot": ["plot", src, "-o", out / "plot.png", "--what", "joints"],
    }


def damaged_copies(src, tmp_path):
    data = src.read_bytes()
    rng = random.Random(27)
    for _ in range(N_FLIPS):
        b = bytearray(data)
        at = rng.randrange(8, len(b) - 3)
        for j in range(3):
            b[at + j] ^= rng.randrange(1, 256)
        yield f"flip@{at}", bytes(b)
    for i in range(N_CUTS):
        yield f"cut@{i}", data[: rng.randrange(0, len(data))]


def test_every_reading_command_ends_in_one_line_on_a_damaged_file(recording, tmp_path):
    clean = digest(recording)
    seen = {"error": 0, "ok": 0, "chunk named": 0}
    for i, (name, data) in enumerate(damaged_copies(recording, tmp_path)):
        bad = tmp_path / f"{name}.mcap"
        bad.write_bytes(data)
        for cmd, argv in commands(bad, tmp_path / name).items():
            if cmd in HEAVY and i % 3:
                continue
            (tmp_path / name).mkdir(exist_ok=True)
            try:
                code = run_cli(argv)
            except RecordingError as e:  # the CLI prints it as one `error:` line, exit 2
                line = str(e)
                assert "\n" not in line and "Traceback" not in line, (name, cmd, line)
                if "damaged" in line:
                    assert "chunk" in line and f"qddhand recover {bad}" in line, line
                    seen["chunk named"] += 1
                seen["error"] += 1
                continue
            assert code == 0, (name, cmd, code)
            seen["ok"] += 1
        # never damaged data read as intact: the digest is the original's, or an error
        with contextlib.suppress(RecordingError):
            assert digest(bad) == clean, name
    assert seen["error"] and seen["chunk named"], seen


def test_recover_skips_a_damaged_chunk_and_keeps_the_others(recording, tmp_path):
    data = bytearray(recording.read_bytes())
    from mcap.reader import make_reader

    with open(recording, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    assert len(chunks) >= 3
    mid = chunks[len(chunks) // 2]
    at = mid.chunk_start_offset + mid.chunk_length // 2
    data[at : at + 3] = bytes(x ^ 0xA5 for x in data[at : at + 3])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=rf"chunk {len(chunks) // 2 + 1} \("):
        digest(bad)
    n, kept = recover(bad, tmp_path / "r.mcap")
    assert kept == len(chunks) - 1
    r = open_recording(tmp_path / "r.mcap")
    assert r.metadata["recovered"]["damaged_chunks"] == 1
    assert 0 < n < open_recording(recording).message_count
    digest(tmp_path / "r.mcap")  # reads whole
