"""``qddhand board-emulator``: one finger's SimpleFOC board emulated behind a pseudo-terminal
(services/foc/emulator.py), so that the foc bridge runs against a serial line here."""

from __future__ import annotations

import argparse

from qddhand.services.errors import ConfigError
from qddhand.services.shell import config as cfgmod


def cmd_board_emulator(a: argparse.Namespace) -> int:
    from qddhand.services.foc.emulator import run_board

    if not a.pty:
        raise ConfigError("board-emulator needs --pty (a pseudo-terminal is its one line)")
    cfg = cfgmod.resolve("board", a, env=cfgmod.realtime_default(), finger=a.finger)
    return run_board(cfg, a.link or "")


def add_command(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "board-emulator",
        help="emulate one finger's SimpleFOC board behind a pseudo-terminal (for the foc bridge)",
        description="Open a pseudo-terminal, print its device path (the port to give "
        "`qddhand service foc --finger N --serial PATH`) and answer the serial protocol of "
        "docs/serial_protocol.md on it as finger N's board would: a stock SimpleFOC sketch "
        "(Commander motors A and B, monitoring) driving the foc service's board model. Its "
        "rotor state comes from physics over Zenoh and the torque it applies goes back to "
        "physics on finger/N/board (physics with QDD_SERIAL_BOARDS=true; `qddhand run "
        "--serial-boards` starts it all). Realtime only (the default clock here). SIGUSR1 "
        "resets the board (boot banner, motors off); exiting closes the line, as an "
        "unplugged cable. Runs until physics ends or SIGTERM.",
    )
    s.add_argument("--finger", type=int, help="finger index (its board)")
    s.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    s.add_argument("--link", help="also make this symlink to the pseudo-terminal (removed at exit)")
    cfgmod.add_arguments(s)
    s.set_defaults(fn=cmd_board_emulator)
