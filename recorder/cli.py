"""The recording subcommands of ``qddhand``: info, digest, export, recover, replay, resim, plot.

``add_commands(sub)`` adds them to the subparsers of the main parser; each sets
``fn=<handler>`` (the convention of services/cli.py). A handler takes the parsed
namespace and returns the exit code; a user mistake or a bad file raises
:class:`~qddhand.recorder.errors.RecordingError`, which the caller prints as one ``error:`` line
and turns into exit code 2. Ctrl-C during replay returns 130.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from qddhand.recorder.errors import RecordingError

_EXIT_BAD = (
    "Exit 2 with one 'error:' line for a bad file (missing, a directory without a split "
    "recording, empty, not MCAP, a truncated one -- salvage it with `qddhand recover` -- or an "
    "MCAP written by something else), a split set missing a split, or a bad option."
)
_SPLITS = (
    "A split recording (`qddhand run --split-size/--split-duration`) is read as one "
    "session: give its directory, or its files. Its counts are the unsplit recording's: the "
    "latched messages repeated at each split's head count once.\n\n"
)
_EPILOG = "exit codes: 0 success, 2 bad input"


def _out(text: str) -> None:
    sys.stdout.write(text + ("\n" if not text.endswith("\n") else ""))
    sys.stdout.flush()


def _positive_rate(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 (got {text})")
    return v


def _tolerance(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0 (got {text})")
    return v


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds (got {text})")
    return v


def add_selection_options(p: argparse.ArgumentParser) -> None:
    """``--keys``, ``--exclude``, ``--start``, ``--end`` (recorder.selection)."""
    g = p.add_argument_group(
        "selection",
        "Which part of FILE: keys by fnmatch globs on the whole key ('*' also matches '/'), "
        "and a window of session time in s (control time in lockstep; since the session's "
        "start in realtime, as `qddhand info` prints it).",
    )
    g.add_argument(
        "--keys",
        action="append",
        metavar="GLOB",
        help="only keys matching a glob (comma-separated, repeatable), "
        "e.g. 'hand/*/finger/*/encoder,hand/*/truth'",
    )
    g.add_argument(
        "--exclude",
        action="append",
        metavar="GLOB",
        help="leave out keys matching a glob (comma-separated, repeatable), e.g. '*/health/*'",
    )
    g.add_argument("--start", type=_seconds, metavar="S", help="from this session time, s")
    g.add_argument("--end", type=_seconds, metavar="S", help="up to (not including) this time, s")


def selection_from_args(a: argparse.Namespace):
    """The :class:`~qddhand.recorder.selection.Selection` of
    :func:`add_selection_options`' options."""
    from qddhand.recorder.selection import Selection, split_globs

    keys, exclude = split_globs(a.keys), split_globs(a.exclude, "--exclude")
    return Selection(keys, exclude, a.start, a.end)


def _new_output(path: str, what: str, overwrite_ok: bool = True) -> Path:
    """An output file path we can create, else RecordingError (checked before any work)."""
    p = Path(path)
    if p.is_dir():
        raise RecordingError(f"{what} {p} is a directory; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise RecordingError(f"{what} {p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise RecordingError(f"{what} {p}: not writable")
    if p.exists() and not overwrite_ok:
        raise RecordingError(f"{what} {p} exists; remove it or choose another name")
    return p


# -- handlers -----------------------------------------------------------------------------
def cmd_info(a: argparse.Namespace) -> int:
    from qddhand.recorder.tools import info, verify

    text = info(a.file)
    if a.verify:
        text += "\n" + verify(a.file)  # RecordingError (one line) for a damaged chunk
    _out(text)
    return 0


def cmd_digest(a: argparse.Namespace) -> int:
    from qddhand.recorder.tools import digest

    _out(f"{digest(a.file)}  {' '.join(a.file)}")
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    if a.ros2:
        from qddhand.recorder.ros2_export import export_ros2
        from qddhand.recorder.ros2_messages import Ros2Unavailable

        if not a.output:
            raise RecordingError("--ros2 writes one file: give it with -o OUT.mcap")
        dst = _new_output(a.output, "-o")
        try:
            _out(export_ros2(a.file, dst, selection_from_args(a)).summary())
        except Ros2Unavailable as e:
            raise RecordingError(str(e)) from None
        return 0
    if a.foxglove:
        from qddhand.recorder.foxglove_export import export_foxglove

        if not a.output:
            raise RecordingError("--foxglove writes one file: give it with -o OUT.mcap")
        dst = _new_output(a.output, "-o")
        progress = True if a.progress else None
        _out(export_foxglove(a.file, dst, selection_from_args(a), progress=progress).summary())
        return 0
    from qddhand.recorder.tools import export_csv

    if a.output:
        raise RecordingError("-o is the file of --foxglove and --ros2; --csv writes into its DIR")
    out = Path(a.csv)
    if out.exists() and not out.is_dir():
        raise RecordingError(f"--csv {out} exists and is not a directory")
    files = export_csv(a.file, out, selection_from_args(a))
    _out(f"wrote {len(files)} CSV files to {out}/")
    for p in files:
        _out(f"  {p.name}")
    return 0


def cmd_recover(a: argparse.Namespace) -> int:
    from qddhand.recorder import format as fmt
    from qddhand.recorder.reader import check_file, is_complete, open_recording
    from qddhand.recorder.tools import recover

    src = check_file(a.file)
    dst = _new_output(a.output, "-o")
    if dst.exists() and dst.resolve() == src.resolve():
        raise RecordingError(f"recover writes a new file: {dst} is the input")
    if is_complete(src):
        _out(f"note: {src} looks complete (it has an MCAP footer); copying its chunks anyway")
    messages, chunks = recover(src, dst)
    damaged = open_recording(dst).metadata[fmt.RECOVERED].get("damaged_chunks", 0)
    skipped = f" ({damaged} damaged chunks skipped)" if damaged else ""
    _out(f"recovered {messages} messages in {chunks} chunks from {src} into {dst}{skipped}")
    if chunks == 0:
        _out("warning: no complete chunk survived; the output holds only the session metadata")
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    from qddhand.recorder.replay import replay

    rate = None if a.max else a.rate
    res = replay(
        a.file,
        rate=rate,
        loop=a.loop,
        selection=selection_from_args(a),
        hand_id=a.hand_id,
        connect=a.connect,
        progress=True if a.progress else None,
    )
    _out(res.summary(rate, a.hand_id))
    return 130 if res.interrupted else 0


def cmd_resim(a: argparse.Namespace) -> int:
    from qddhand.recorder.resim import resim

    res = resim(a.file, a.set or (), a.tolerance)
    _out(res.summary())
    return res.exit_code


def cmd_plot(a: argparse.Namespace) -> int:
    from qddhand.recorder.plot import plot
    from qddhand.recorder.split_set import open_recordings

    dst, panels = plot(a.file, a.output, a.what)
    _out(f"wrote {dst} ({dst.stat().st_size / 1024:.0f} kB; panels {','.join(panels)})")
    users = open_recordings(a.file).user_channels
    if users:
        _out(f"note: user streams not plotted (no panel of theirs): {', '.join(users)}")
    return 0


# -- parser -------------------------------------------------------------------------------
def _parser(sub: argparse._SubParsersAction, name: str, help: str, description: str, epilog=None):
    return sub.add_parser(
        name,
        help=help,
        description=description,
        epilog=epilog or _EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add info, digest, export, recover, replay, resim and plot to ``sub``."""
    file_help = "recording (.mcap) written by the qddhand recorder"
    set_help = (
        "recording (.mcap) written by the qddhand recorder, or a split recording "
        "(--split-size/--split-duration): its directory, or its files in any order"
    )

    def session_arg(s: argparse.ArgumentParser) -> None:
        s.add_argument("file", metavar="FILE", nargs="+", help=set_help)

    s = _parser(
        sub,
        "info",
        "summarise a recording: duration, session, verdict, channels with counts and rates",
        "Print what FILE holds: control-time duration, message and chunk counts, the session "
        "(scenario, seed, clock, hand id, start time, git revision), software versions, the "
        "verdict, and every channel (key) with its schema, message count and rate; a user "
        "stream (a key outside the built-in contract, recorded with the JSON Schema its "
        "publisher served) is listed like any other, marked 'user'.\n\n" + _SPLITS + _EXIT_BAD,
    )
    session_arg(s)
    s.add_argument(
        "--verify",
        action="store_true",
        help="also read every chunk and check its CRC (info alone reads the summary only); "
        "a damaged chunk is one error line naming it and its time range, exit 2",
    )
    s.set_defaults(fn=cmd_info)

    s = _parser(
        sub,
        "digest",
        "print a sha256 of a recording's content (equal for two identical lockstep runs)",
        "Print the sha256 of every message except health, in (key, control time, payload) "
        "order, with wall-clock fields removed (user streams included). Two lockstep runs "
        "of the same scenario, seed and code give the same digest, so it checks "
        "determinism; a split set's digest is the unsplit recording's.\n\n" + _SPLITS + _EXIT_BAD,
    )
    session_arg(s)
    s.set_defaults(fn=cmd_digest)

    s = _parser(
        sub,
        "export",
        "export a recording: one CSV per channel, or an MCAP file Foxglove opens (3D scene)",
        "Decode and validate every selected message of FILE and write it out:\n\n"
        "--csv DIR: one CSV per channel into DIR (created if needed), named after the key "
        "(hand/h0/finger/0/encoder -> finger_0_encoder.csv); columns are the flattened "
        "fields (fingertip_m.0.1) and session_s. User streams' channels are decoded with "
        "the JSON Schema recorded for them (validated as the recorder did) and exported like "
        "any other, in both forms.\n\n"
        "--foxglove -o OUT.mcap: an MCAP file for Foxglove (open it with File > Open local "
        "file): every key as a JSON channel with its JSON Schema at its recorded time "
        "(lockstep: control time from 0; realtime: wall-clock time), the session metadata, "
        "the verdict (metadata 'outcome') and the scenario attachment. Panels: 3D shows "
        "/scene (palm, finger links, fingertips and every scenario object at their "
        "ground-truth poses), /tf (frames world, palm, fingerN, fingerN/link1, "
        "fingerN/link2, fingerN/tip) and the coordinator's /desired (green) and /estimate "
        "(magenta) fingertips, about 30 Hz; Plot takes any field, e.g. "
        "hand/h0/truth.fingertip_m[0][1] or hand/h0/finger/0/encoder.i_q_a[0]; State "
        "Transitions shows hand/h0/coordinator/state.phase (the task phases); Raw Messages "
        "shows hand/h0/event/* and the health. The scene needs the truth and coordinator "
        "state keys in the selection. A progress line goes to stderr on a terminal (or with "
        "--progress).\n\n"
        "--ros2 -o OUT.mcap: a ROS 2 bag in one MCAP file (ros2msg schemas, CDR messages): "
        "/hand/ID/joint_states (sensor_msgs/JointState from the encoders), /tf and /tf_static "
        "(the finger links), /hand/ID/fingerN/tip and /hand/ID/truth/fingerN/tip "
        "(geometry_msgs/PointStamped) and every key as std_msgs/String JSON on its ROS name "
        "(docs/how-to/use-with-ros2.md). Needs the ros2 extra.\n\n"
        + _SPLITS
        + _EXIT_BAD
        + " For --foxglove and --ros2 also an OUT that cannot be written or is FILE.",
    )
    session_arg(s)
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument("--csv", metavar="DIR", help="write one CSV per channel into DIR")
    what.add_argument(
        "--foxglove", action="store_true", help="write one Foxglove-ready MCAP file (-o)"
    )
    what.add_argument("--ros2", action="store_true", help="write one ROS 2 bag MCAP file (-o)")
    s.add_argument("-o", "--output", metavar="OUT", help="the file of --foxglove or --ros2")
    s.add_argument("--progress", action="store_true", help="show progress even if not a tty")
    add_selection_options(s)
    s.set_defaults(fn=cmd_export)

    s = _parser(
        sub,
        "recover",
        "salvage the complete chunks of a truncated recording into a new file",
        "Read FILE (typically truncated: the recorder was killed) front to back and write "
        "every complete, CRC-valid chunk, with the session metadata and attachments, into a "
        "new, finished recording OUT that every other subcommand can read. OUT gets a "
        "'recovered' metadata record.\n\nExit 0 when OUT was written; 2 for a file that is "
        "not an MCAP recording, missing, empty, a directory, or an OUT that cannot be "
        "written (or is FILE itself).",
    )
    s.add_argument("file", metavar="FILE", help="the truncated recording")
    s.add_argument("-o", "--output", required=True, metavar="OUT", help="new recording to write")
    s.set_defaults(fn=cmd_recover)

    s = _parser(
        sub,
        "replay",
        "republish a recording onto Zenoh at 1x, Nx or full speed, optionally as another hand",
        "Publish every message of FILE, in control-time order, on its recorded key (or the "
        "same stream of hand NEW with --hand-id) with the recorded payload bytes, keeping "
        "the recorded relative timing scaled by --rate, or as fast as possible with --max. "
        "Health, events and the verdict are replayed as recorded; tick and t_ns are as "
        "recorded. A user stream's schema (recorded with it) is served on its schema key "
        "while the replay runs, so a recorder or viewer on the other side takes it too. "
        "Connects as a Zenoh client to --connect (a running router). A progress "
        "line goes to stderr when it is a terminal (or with --progress), a summary line to "
        "stdout. Ctrl-C stops the replay cleanly.\n\n" + _SPLITS + "Exit 0 when done, 130 on "
        "Ctrl-C, 2 for a bad file (or split set) or option, a selection that leaves no "
        "channel or no message, or no router at --connect.",
        epilog="exit codes: 0 done, 130 interrupted, 2 bad input",
    )
    session_arg(s)
    speed = s.add_mutually_exclusive_group()
    speed.add_argument(
        "--rate",
        type=_positive_rate,
        default=1.0,
        metavar="R",
        help="time scale: 1 = physical time (default), 2 = twice as fast, 0.5 = half speed",
    )
    speed.add_argument("--max", action="store_true", help="as fast as possible (no pacing)")
    s.add_argument(
        "--loop", action="store_true", help="start again at the end (of --end), until Ctrl-C"
    )
    s.add_argument("--hand-id", metavar="NEW", help="publish under hand NEW (hand/NEW/...) instead")
    s.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        metavar="ENDPOINT",
        help="Zenoh router endpoint (default tcp/127.0.0.1:7447)",
    )
    s.add_argument("--progress", action="store_true", help="show progress even if not a tty")
    add_selection_options(s)
    s.set_defaults(fn=cmd_replay)

    s = _parser(
        sub,
        "resim",
        "re-run the current coordinator on a recording's encoder readings, diff its commands",
        "Rebuild the coordinator from FILE's session (the attached scenario TOML and its "
        "--set overrides, the hand parameters), feed it the recorded encoder readings of "
        "every finger at every impedance tick, and compare its torque commands with the "
        "recorded ones: print the first tick where a command differs by more than "
        "--tolerance and the largest error per finger and motor. Extra --set overrides "
        "apply to the re-simulated coordinator only (to test new gains or a new controller "
        "against an old recording).\n\nExit 0 when every command is within tolerance, 1 "
        "when they diverge, 2 for a bad file or option.",
        epilog="exit codes: 0 within tolerance, 1 diverged, 2 bad input",
    )
    s.add_argument("file", metavar="FILE", help=file_help + ", or a split recording's directory")
    s.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario key for the resim only, e.g. task.k_n_m=[150,150] (repeatable)",
    )
    s.add_argument(
        "--tolerance",
        type=_tolerance,
        default=0.0,
        metavar="NM",
        help="largest accepted |difference| per motor torque, N*m (default 0: exact)",
    )
    s.set_defaults(fn=cmd_resim)

    s = _parser(
        sub,
        "plot",
        "draw report figures of a recording (joints, fingertips, torques, ...) into a PNG",
        "Draw stacked panels of FILE into OUT (.png, .svg or .pdf): joints (joint angles, "
        "estimate and truth), fingertips (x and y, estimate vs desired vs truth), torques "
        "(motor torque commands), currents (measured i_q), timing (loop period p50/p99 and "
        "loop rate per service) and force (scale and contact forces). Coordinator events "
        "are marked with vertical lines. User streams have no panel: they are noted, not "
        "drawn.\n\nExit 0 when OUT was written; 2 for a bad file, "
        "an unknown panel or one without data, or an OUT that cannot be written.",
    )
    s.add_argument("file", metavar="FILE", help=file_help + ", or a split recording's directory")
    s.add_argument(
        "--what",
        metavar="PANELS",
        help="comma-separated panels among joints,fingertips,torques,currents,timing,force "
        "(default: every panel that has data)",
    )
    s.add_argument("-o", "--output", required=True, metavar="OUT", help="figure file to write")
    s.set_defaults(fn=cmd_plot)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m recorder.cli``) until services/cli.py wires these in."""
    p = argparse.ArgumentParser(prog="qddhand", description="qddhand recording tools")
    add_commands(p.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    a = p.parse_args(argv)
    try:
        return a.fn(a)
    except RecordingError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
