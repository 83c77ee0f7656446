"""The recording subcommands through their argparse wiring (recorder.cli.add_commands)."""

import argparse
import csv
import subprocess
import sys

import pytest
from mcap.writer import Writer

from qddhand.recorder import synthetic
from qddhand.recorder.cli import add_commands, main
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.reader import open_recording
from qddhand.recorder.tools import digest

COMMANDS = ("info", "digest", "export", "recover", "replay", "resim", "plot")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qddhand")
    add_commands(p.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    return p


def run(argv):
    a = _parser().parse_args([str(x) for x in argv])
    return a.fn(a)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    p = tmp_path_factory.mktemp("cli") / "s.mcap"
    synthetic.write_session(p, ticks=60)
    return p


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        _parser().parse_args([cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: qddhand {cmd}" in out
    assert "Exit" in out and "exit codes:" in out  # the description names the exit codes
    assert len(out) > 400  # a real description, not just the usage line


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["--help"])
    out = capsys.readouterr().out
    for cmd in COMMANDS:
        assert cmd in out


def test_info(session, capsys):
    assert run(["info", session]) == 0
    out = capsys.readouterr().out
    assert "scenario=press" in out and "hand/h0/rotor" in out and "PASSED" in out
    assert "deadlines" not in out  # a lockstep loop has none


def test_digest(session, capsys):
    assert run(["digest", session]) == 0
    out = capsys.readouterr().out
    assert out.split()[0] == digest(session) and len(out.split()[0]) == 64


def test_export(session, tmp_path, capsys):
    out_dir = tmp_path / "csv"
    assert run(["export", session, "--csv", out_dir]) == 0
    assert "CSV files to" in capsys.readouterr().out
    files = sorted(p.name for p in out_dir.iterdir())
    assert "finger_0_encoder.csv" in files and "truth.csv" in files
    with open(out_dir / "finger_0_encoder.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 60 and rows[3]["tick"] == "3"


def test_export_onto_a_file_is_refused(session, tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(RecordingError, match="not a directory"):
        run(["export", session, "--csv", f])


def test_recover_truncated(session, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = session.read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    with pytest.raises(RecordingError, match="qddhand recover"):
        run(["info", cut])
    out = tmp_path / "out.mcap"
    assert run(["recover", cut, "-o", out]) == 0
    assert "recovered" in capsys.readouterr().out
    rec = open_recording(out)
    assert rec.message_count > 0 and "recovered" in rec.metadata
    assert run(["info", out]) == 0


def test_recover_onto_itself(session, tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(session.read_bytes()[:-100])
    with pytest.raises(RecordingError, match="is the input"):
        run(["recover", p, "-o", p])


@pytest.mark.parametrize(
    "dest, match",
    [("missing_dir/out.mcap", "does not exist"), (".", "is a directory")],
)
def test_recover_unwritable_output(session, tmp_path, dest, match):
    with pytest.raises(RecordingError, match=match):
        run(["recover", session, "-o", tmp_path / dest])


def _foreign(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foo.Bar", "protobuf", b"\x00")
        cid = w.register_channel("/camera", "protobuf", sid)
        w.add_message(cid, 1, b"\x01", 1)
        w.finish()
    return path


def _bad_inputs(tmp_path, session):
    """name -> (path, expected message) of every kind of bad input file."""
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("not a recording\n")
    data = session.read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(data[: len(data) // 2])
    return {
        "missing": (tmp_path / "nope.mcap", "no such recording"),
        "directory": (tmp_path, "is a directory"),
        "empty": (tmp_path / "empty.mcap", "empty"),
        "not_mcap": (tmp_path / "text.mcap", "not an MCAP file"),
        "truncated": (tmp_path / "trunc.mcap", r"truncated.*qddhand recover"),
        "foreign": (_foreign(tmp_path / "foreign.mcap"), "not a qddhand recording"),
    }


BAD = ("missing", "directory", "empty", "not_mcap", "truncated", "foreign")


@pytest.mark.parametrize("kind", BAD)
@pytest.mark.parametrize(
    "argv",
    [
        ["info"],
        ["digest"],
        ["export", "--csv", "{tmp}/csv"],
        ["resim"],
        ["plot", "-o", "{tmp}/p.png"],
        ["replay", "--max", "--connect", "tcp/127.0.0.1:1"],
    ],
    ids=["info", "digest", "export", "resim", "plot", "replay"],
)
def test_bad_input_files(kind, argv, tmp_path, session):
    path, match = _bad_inputs(tmp_path, session)[kind]
    args = [argv[0], path] + [x.format(tmp=tmp_path) for x in argv[1:]]
    with pytest.raises(RecordingError, match=match):
        run(args)


@pytest.mark.parametrize("kind", ("missing", "directory", "empty", "not_mcap"))
def test_recover_bad_input(kind, tmp_path, session):
    path, match = _bad_inputs(tmp_path, session)[kind]
    with pytest.raises(RecordingError, match=match):
        run(["recover", path, "-o", tmp_path / "out.mcap"])


@pytest.mark.parametrize(
    "argv, match",
    [
        (["replay", "{s}", "--keys", "hand/*/nothing*"], "leaves no channel"),
        (["replay", "{s}", "--keys", ","], "at least one glob"),
        (["replay", "{s}", "--hand-id", "bad id!"], "hand id"),
        (["replay", "{s}", "--connect", "localhost"], "expected an endpoint"),
        (["plot", "{s}", "-o", "{tmp}/nodir/p.png"], "does not exist"),
        (["plot", "{s}", "-o", "{tmp}"], "is a directory"),
        (["plot", "{s}", "-o", "{tmp}/p.txt"], "must end in"),
        (["plot", "{s}", "-o", "{tmp}/p.png", "--what", "joints,nose"], "unknown panel 'nose'"),
        (["resim", "{s}", "--set", "task.k_n_m"], "expected KEY=VALUE"),
    ],
)
def test_bad_options(argv, match, session, tmp_path):
    with pytest.raises(RecordingError, match=match):
        run([x.format(s=session, tmp=tmp_path) for x in argv])


@pytest.mark.parametrize(
    "argv",
    [
        ["replay", "{s}", "--rate", "0"],
        ["replay", "{s}", "--rate", "-1"],
        ["replay", "{s}", "--rate", "2", "--max"],
        ["resim", "{s}", "--tolerance", "nan"],
        ["export", "{s}"],
        ["plot", "{s}"],
    ],
)
def test_argparse_rejects(argv, session, capsys):
    with pytest.raises(SystemExit) as e:
        _parser().parse_args([x.format(s=session) for x in argv])
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_main_prints_one_error_line(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no such recording") and err.count("\n") == 1


def test_module_entry_point(session):
    r = subprocess.run(
        [sys.executable, "-m", "qddhand.recorder.cli", "digest", str(session)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and r.stdout.split()[0] == digest(session)
