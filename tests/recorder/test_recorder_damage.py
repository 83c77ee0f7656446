"""A damaged recording, met as a new user meets it: every CLI subcommand that reads a
recording (qddhand.cli.main, in-process) either succeeds or ends with exit 2 and one
``error:`` line, never a traceback, and never reads damaged data as intact (a digest is the
original's or an error). A damaged chunk is named with its number, byte offset and time
range, pointing to ``qddhand recover``, which salvages the others. Fuzzed (hypothesis) over
bytes flipped anywhere, bytes flipped in one chunk's compressed data, and cuts."""

from __future__ import annotations

import contextlib
import io
import socket
import tempfile
from pathlib import Path

import pytest
from helpers import standalone_router
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from qddhand.cli import main
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.salvage import recover
from qddhand.recorder.tools import digest

#: every reading subcommand -> (argv of file F into out dir O, examples); {R}: the router,
#: {P}: a port taken (view reads the file, then fails to serve: one line either way)
READERS = {
    "info": (["info", "F"], 10),
    "info --verify": (["info", "--verify", "F"], 10),
    "digest": (["digest", "F"], 10),
    "export --csv": (["export", "--csv", "O/csv", "F"], 6),
    "export --foxglove": (["export", "--foxglove", "F", "-o", "O/fox.mcap"], 5),
    "plot": (["plot", "F", "-o", "O/plot.png", "--what", "joints"], 5),
    "resim": (["resim", "F"], 8),
    "recover": (["recover", "F", "-o", "O/rec.mcap"], 8),
    "replay": (["replay", "F", "--max", "--connect", "{R}", "--keys", "*/truth"], 5),
    "view --from": (["view", "--from", "F", "--connect", "{R}", "--port", "{P}"], 5),
}
#: the commands that read the messages: a damaged chunk is their error
READ_MESSAGES = set(READERS) - {"recover", "view --from"}
#: the chunk record's fields before its compressed records (opcode .. records length)
CHUNK_HEAD = 1 + 8 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from qddhand import run_scenario

    path = tmp_path_factory.mktemp("damage") / "press.mcap"
    res = run_scenario("press", overrides={"duration_s": 1.5}, record=path, hand_id="dmg0",
                       log_dir=str(path.parent / "logs"))  # fmt: skip
    assert res.code == 0 and res.recording == path, res
    return path


@pytest.fixture(scope="module")
def chunks(recording):
    """The recording's chunk indexes in file order."""
    with open(recording, "rb") as f:
        out = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(out) >= 2
    return out


@pytest.fixture(scope="module")
def clean(recording) -> str:
    return digest(recording)


@pytest.fixture(scope="module")
def places(tmp_path_factory):
    """{R}: a router's endpoint, {P}: a port something listens on (for replay and view)."""
    with (
        standalone_router(tmp_path_factory.mktemp("router") / "router.log") as port,
        socket.socket() as taken,
    ):
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        yield {"{R}": f"tcp/127.0.0.1:{port}", "{P}": str(taken.getsockname()[1])}


def qddhand(argv) -> tuple[int, str, str]:
    """``qddhand ARGV`` in-process: (exit code, stdout, stderr); an exception escapes."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def damage(data: bytes, chunks, draw) -> tuple[str, bytes, int | None]:
    """(what, damaged bytes, index of the chunk whose compressed data changed or None)."""
    kind = draw(st.sampled_from(["flip", "chunk", "cut"]))
    if kind == "cut":
        n = draw(st.integers(0, len(data) - 1))
        return f"cut@{n}", data[:n], None
    hit = None
    if kind == "chunk":
        hit = draw(st.integers(0, len(chunks) - 1))
        c = chunks[hit]
        at = draw(
            st.integers(
                c.chunk_start_offset + CHUNK_HEAD, c.chunk_start_offset + c.chunk_length - 3
            )
        )
    else:
        at = draw(st.integers(8, len(data) - 3))
    b = bytearray(data)
    for j, x in enumerate(draw(st.lists(st.integers(1, 255), min_size=3, max_size=3))):
        b[at + j] ^= x
    return f"{kind}@{at}", bytes(b), hit


def flip_mid_chunk(recording: Path, chunks, d: Path):
    """The recording with 3 bytes flipped in the middle of its middle chunk, as ``d``/bad.mcap:
    (that chunk's index, the chunk, the file)."""
    data = bytearray(recording.read_bytes())
    k = len(chunks) // 2
    c = chunks[k]
    at = c.chunk_start_offset + c.chunk_length // 2
    data[at : at + 3] = bytes(x ^ 0xA5 for x in data[at : at + 3])
    bad = d / "bad.mcap"
    bad.write_bytes(bytes(data))
    return k, c, bad


def run_reader(argv, bad: Path, tmp: str, places) -> tuple[int, str, str]:
    """A READERS command line run on file ``bad`` with its outputs in ``tmp``."""
    args = [str(bad) if a == "F" else a.replace("O/", f"{tmp}/") for a in argv]
    return qddhand([places.get(a, a) for a in args])


@pytest.mark.parametrize("cmd", sorted(READ_MESSAGES))
def test_a_damaged_chunk_is_named_by_every_command_that_reads_the_messages(
    cmd, recording, chunks, places, tmp_path
):
    """The fuzz's claim on one sure case (its draws may flip no chunk for some command):
    3 bytes flipped mid-chunk make the command exit 2 with one line naming that chunk."""
    k, c, bad = flip_mid_chunk(recording, chunks, tmp_path)
    code, _, err = run_reader(READERS[cmd][0], bad, str(tmp_path), places)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    assert f"chunk {k + 1} (byte {c.chunk_start_offset}, " in err, err
    assert f"`qddhand recover {bad} -o OUT.mcap`" in err, err


@pytest.mark.parametrize("cmd", list(READERS))
def test_a_reading_command_on_a_damaged_file_ends_in_one_line(
    cmd, recording, chunks, places, clean
):
    argv, examples = READERS[cmd]
    data = recording.read_bytes()

    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
    @given(st.data())
    def check(d):
        what, bad_bytes, hit = damage(data, chunks, d.draw)
        with tempfile.TemporaryDirectory() as tmp:
            bad = Path(tmp) / "bad.mcap"
            bad.write_bytes(bad_bytes)
            code, out, err = run_reader(argv, bad, tmp, places)
        if code == 0:
            # a command reads only the chunks holding its keys (digest: no health; resim: the
            # encoders), so it may succeed past a damaged chunk it never reads (CI: the last
            # chunk of health alone); reading it, it fails (the test above); verify reads all
            assert hit is None or cmd != "info --verify", (what, out)
            if cmd == "digest":  # never damaged data read as intact
                assert out.startswith(clean), what
            return
        assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, (what, err)
        assert "Traceback" not in err, (what, err)
        if hit is not None and cmd in READ_MESSAGES:
            c = chunks[hit]
            assert f"chunk {hit + 1} (byte {c.chunk_start_offset}, " in err, (what, err)
            assert f"`qddhand recover {bad} -o OUT.mcap`" in err, (what, err)

    check()


def test_recover_skips_a_damaged_chunk_and_keeps_the_others(recording, chunks, tmp_path):
    k, mid, bad = flip_mid_chunk(recording, chunks, tmp_path)
    n = len(chunks)
    with pytest.raises(RecordingError, match=rf"chunk {k + 1} \(byte {mid.chunk_start_offset}, "):
        digest(bad)
    code, _, err = qddhand(["info", "--verify", bad])
    assert code == 2 and f"of {n} damaged" in err and f"salvages the {n - 1} intact" in err, err
    assert qddhand(["info", "--verify", recording])[1].endswith(
        f"verify     {n} chunks read, every CRC matches\n"
    )
    messages, kept = recover(bad, tmp_path / "r.mcap")
    assert kept == n - 1
    r = open_recording(tmp_path / "r.mcap")
    assert r.metadata["recovered"]["damaged_chunks"] == 1
    assert 0 < messages < open_recording(recording).message_count
    digest(tmp_path / "r.mcap")  # reads whole


def test_a_damaged_attachment_is_named_by_every_reader_and_left_out_by_recover(
    recording, places, tmp_path
):
    """mcap's reader skips an attachment's CRC: a byte flipped in the scenario file the
    recording carries was read as a broken scenario (``view`` then printed a note with a
    UnicodeDecodeError before its error line)."""
    with open(recording, "rb") as f:
        (ix, *_) = [a for a in make_reader(f).get_summary().attachment_indexes]
    data = bytearray(recording.read_bytes())
    data[ix.offset + ix.length - 10] ^= 0x5A  # in its data, before the CRC
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    for cmd, (argv, _) in READERS.items():
        if cmd == "recover":
            continue
        code, _, err = run_reader(argv, bad, str(tmp_path), places)
        assert code == 2 and err.count("\n") == 1, (cmd, err)
        assert f"attachment {ix.name!r} damaged (its CRC does not match)" in err, (cmd, err)
        assert f"`qddhand recover {bad} -o OUT.mcap`" in err, (cmd, err)
    messages, _ = recover(bad, tmp_path / "r.mcap")
    r = open_recording(tmp_path / "r.mcap")
    assert ix.name not in r.attachments and messages == r.message_count
    assert r.metadata["recovered"]["damaged_attachments"] == [ix.name]
