"""``qddhand``: the one command of the project. Every subcommand has ``--help``.

User mistakes (bad flags, unknown scenario, bad file) print one ``error:`` line and exit
non-zero; they never print a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence

from qddhand.hand_options import add_hand_options
from qddhand.recorder.errors import RecordingError
from qddhand.scenarios.errors import ScenarioError
from qddhand.services.errors import ServiceError
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell import deadlines
from qddhand.services.shell.security.profile import AUTHS, PROFILES
from qddhand.services.shell.stamps import STAMP_CLOCKS

SERVICES = ("router", "physics", "foc", "board", "coordinator", "recorder", "viewer")
# the service options a client tool takes (which stack, and how to authenticate to it)
TOOL_OPTIONS = ("hand_id", "connect", "profile", "certs", "auth", "identity")
#: `qddhand view` waits this long for the hand's first message unless told otherwise
#: (the service waits startup_timeout_s: it starts with its stack)
VIEW_WAIT_S = 5.0
#: `qddhand view`'s own spelling of the service options it takes
VIEW_FLAGS = {
    "view_host": "--host",
    "view_port": "--port",
    "view_max_hz": "--max-hz",
    "startup_timeout_s": "--wait-s",
}


def _service_body(name: str) -> Callable:
    if name == "router":
        from qddhand.services.router.service import body
    elif name == "physics":
        from qddhand.services.physics.service import body
    elif name == "coordinator":
        from qddhand.services.coordinator.service import body
    elif name == "viewer":
        from qddhand.recorder.viewer import body
    else:
        from qddhand.recorder.service import body
    return body


def cmd_service(a: argparse.Namespace) -> int:
    from qddhand.services.shell.runner import run_service

    serial = a.name == "board" or (a.name == "foc" and getattr(a, "serial", None))
    env = cfgmod.realtime_default() if serial else None
    if a.node_name:
        if a.finger is not None:
            raise ServiceError("--node-name names a node that has no --finger")
        cfgmod.check_node_name(a.node_name)
    cfg = cfgmod.resolve(a.node_name or a.name, a, env=env, finger=a.finger)
    if a.name == "board":  # `qddhand board-emulator`, its link at --serial
        from qddhand.services.foc.emulator import run_board

        return run_board(cfg, cfg.serial)
    if a.name == "foc":  # before the bus: its hand loaded, --finger checked (and the
        from qddhand.services.foc.bridge import connect  # bridge's board configured)
        from qddhand.services.foc.service import prepare

        make = connect if cfg.serial else prepare
        body = make(cfg)
        if cfg.episodes:  # each episode's board anew, from its own seed
            body = lambda c, bus, log: make(c)(c, bus, log)  # noqa: E731
    else:
        body = _service_body(a.name)
        if a.name == "recorder":  # before the bus starts Zenoh's threads (its arenas)
            from qddhand.services.shell.memory import bound_heap

            bound_heap()
    return run_service(cfg, body, router=a.name == "router")


def cmd_run(a: argparse.Namespace) -> int:
    from qddhand import scripting
    from qddhand.graph_command import files_of
    from qddhand.hand_options import hand_ids

    if a.view and not 0 < a.view_port < 65536:
        raise ServiceError(f"--view-port {a.view_port}: expected a TCP port, 1 to 65535")
    sets = tuple(a.set or ())
    bad = [s for s in sets if "=" not in s]
    if bad:
        raise ServiceError(f"--set {bad[0]!r}: expected KEY=VALUE")
    if a.serial_boards and a.clock != "realtime":
        raise ServiceError("--serial-boards needs --clock realtime (a serial board is not stepped)")
    if a.stamp_clock and a.clock != "realtime":
        raise ServiceError("--stamp-clock needs --clock realtime (lockstep stamps control time)")
    if a.serial_boards and a.profile == "secure":
        raise ServiceError("--serial-boards runs in the open profile (no `board` identity)")
    if not 0 < a.recorder_timeout_s < 1e6:
        raise ServiceError(f"--recorder-timeout-s must be > 0 s (got {a.recorder_timeout_s:g})")
    for flag, v in (("--split-size", a.split_size), ("--split-duration", a.split_duration)):
        if v is not None and not 0 < v < 1e6:
            raise ServiceError(f"{flag} must be > 0 (got {v:g})")
        if v is not None and a.no_record:
            raise ServiceError(f"{flag} splits the recording: it needs one (drop --no-record)")
    hands = hand_ids(a)
    if a.view and len(hands) > 1:
        raise ServiceError("--view watches one hand: run without --hands (or `qddhand view`)")
    opts = scripting.options(
        a.scenario,
        seed=a.seed,
        clock=a.clock,
        overrides=dict(s.split("=", 1) for s in sets),
        graph=files_of(a),
        record=None if a.no_record else (a.record_path or True),
        hand_id=hands[0],
        hands=hands if len(hands) > 1 else (),
        port=a.port,
        stamp_clock=a.stamp_clock or "",
        log_dir=a.log_dir or "",
        timeout_s=a.timeout_s,
        profile=a.profile,
        certs=a.certs,
        auth=a.auth,
        view=a.view,
        view_port=a.view_port,
        serial_boards=a.serial_boards,
        recorder_timeout_s=a.recorder_timeout_s,
        rt_priority=a.rt_priority,
        split_size_mb=a.split_size or 0.0,
        split_duration_s=a.split_duration or 0.0,
    )
    print(f"running scenario {a.scenario} (clock {a.clock}, seed {a.seed})")
    res = scripting.run(opts, on_line=print)
    for h in res.hands:
        of = f" (hand {h.hand_id})" * bool(opts.hands)
        if h.verdict is not None:
            v = h.verdict
            print(f"verdict{of}: {'PASS' if v.passed else 'FAIL'} - {v.reason}")
            for k, val in sorted(v.metrics.items()):
                print(f"  {k} = {val:.6g}")
        if h.loops:
            sched = f"SCHED_FIFO {res.rt_priority}" if res.rt_priority else "normal scheduling"
            print(f"deadlines{of} ({sched}):")
            for line in deadlines.describe(h.loops):
                print(f"  {line}")
            if tip := deadlines.hint(h.loops, res.rt_priority):
                print(f"  note: {tip}")
        for gap in h.lost:
            print(f"warning{of}: lost from the recording: {gap}")
        if h.record_path:
            print(f"recording{of}: {h.record_path}")
    print(f"logs: {res.log_dir}/")
    return res.code


def cmd_view(a: argparse.Namespace) -> int:
    from qddhand.recorder.viewer import bridge, scene_inputs
    from qddhand.services.shell.bus import Bus
    from qddhand.services.shell.log import service_log

    env = {f"{cfgmod.ENV_PREFIX}STARTUP_TIMEOUT_S": str(VIEW_WAIT_S), **os.environ}
    cfg = cfgmod.resolve("viewer", a, env=env, flags=VIEW_FLAGS)
    if a.scene_from:  # a replay: the recording's own hand and scenario
        from qddhand.recorder.foxglove_export import scene_of
        from qddhand.recorder.split_set import open_recordings

        notes: list[str] = []
        inputs = scene_of(open_recordings(a.scene_from), notes)
        for n in notes:
            print(f"note: {n}", file=sys.stderr)
    else:
        inputs = scene_inputs(cfg)
    log = service_log(cfg.name, cfg.log_level)
    with Bus(cfg, log) as bus:
        bridge(cfg, bus, log, *inputs)
    return 0


def cmd_scenarios(a: argparse.Namespace) -> int:
    from qddhand.scenarios.loader import list_scenarios

    rows = list_scenarios()
    width = max((len(n) for n, _ in rows), default=4)
    for name, desc in rows:
        print(f"{name:<{width}}  {desc}")
    return 0


def cmd_params(a: argparse.Namespace) -> int:
    from qddhand.hand_model.errors import HandModelError
    from qddhand.hand_model.params import load_params

    try:
        p = load_params(a.file)
    except HandModelError as e:
        raise ServiceError(str(e)) from None
    print(json.dumps(params_document(p), indent=2))
    return 0


def params_document(p) -> dict:
    """A hand's parameters and the values derived from them, as `qddhand params` prints
    them (and the documentation's hand-parameters reference shows the paper's hand)."""
    d = p.to_dict()
    d["derived"] = {
        "kt_nm_per_a": p.motor.kt_nm_per_a,
        "torque_limit_nm": p.motor.torque_limit_nm,
        "max_voltage_v": p.motor.max_voltage_v,
    }
    return d


def cmd_health(a: argparse.Namespace) -> int:
    from qddhand.probe import check_health

    cfg = cfgmod.resolve("probe", a)
    ok, detail = check_health(cfg, a.name, a.timeout)
    print(detail)
    return 0 if ok else 1


def cmd_status(a: argparse.Namespace) -> int:
    from qddhand.services.shell.params import hand_params, node_graph
    from qddhand.status import hand_services, status

    cfg = cfgmod.resolve("probe", a)
    graph = node_graph(cfg, hand_params(cfg).n_fingers)  # the scenario's (or --params) hand
    services = hand_services(graph)
    return status(cfg, a.once, a.interval, expected=services)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qddhand",
        description="Control stack of the impedance-controlled quasi-direct-drive hand: "
        "Zenoh services (router, physics, foc per finger, coordinator, recorder), scenarios, "
        "recordings.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser(
        "run",
        help="run a scenario on a local stack (the services of compose.yaml) and judge it",
        description="Start router, physics, foc per finger (as many as the scenario's hand "
        "has), coordinator and recorder as local processes, run SCENARIO in lockstep, print "
        "the verdict and the recording's path. With --hands N (or --hand-id A,B,...): one "
        "router, and per hand its own physics, foc boards, coordinator and recorder; one "
        "verdict and one recording per hand; a hand whose service fails stops alone. Exit 0 "
        "on a passed verdict (every hand's), 1 on a failed one, 2 on an error.",
    )
    s.add_argument("scenario", help="scenario name (see `qddhand scenarios`) or TOML path")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    s.add_argument("--clock", choices=cfgmod.CLOCKS, default="lockstep", help="clock mode")
    s.add_argument(
        "--stamp-clock",
        choices=STAMP_CLOCKS,
        help="realtime: the clock every service stamps t_ns on, for all of them (default: "
        "QDD_STAMP_CLOCK, else monotonic; realtime: CLOCK_REALTIME, for services on "
        "synchronised computers, docs/deployment.md)",
    )
    add_hand_options(s, "run the scenario on")
    s.add_argument(
        "--port", type=int, default=0, help="router port on 127.0.0.1 (default: a free one)"
    )
    s.add_argument("--no-record", action="store_true", help="do not record the session")
    s.add_argument(
        "--record-path",
        help="MCAP path (default recordings/DATE_SCENARIO_HAND.mcap); with several hands "
        "one per hand: {hand} in it is the hand id, else _ID is added before .mcap",
    )
    s.add_argument(
        "--split-size",
        type=float,
        metavar="MB",
        help="split the recording (as rosbag2's --max-bag-size) into files of about MB "
        "megabytes (10^6 bytes; a file may pass it by up to one chunk): REC.mcap becomes "
        "the directory REC/ of REC_0.mcap, REC_1.mcap, ..., each a complete recording; the "
        "reading commands take the directory as one session",
    )
    s.add_argument(
        "--split-duration",
        type=float,
        metavar="S",
        help="split the recording (as rosbag2's --max-bag-duration) every S seconds of "
        "session time (control time in lockstep: the same ticks every run); with "
        "--split-size, at whichever comes first",
    )
    s.add_argument("--log-dir", help="directory for the services' logs (default logs/...)")
    from qddhand.graph_command import add_file_option

    add_file_option(s)
    s.add_argument("--timeout-s", type=float, default=10.0, help="longest wait for one message")
    s.add_argument(
        "--recorder-timeout-s",
        type=float,
        default=60.0,
        help="longest wait for a recorder once the other services have ended (it writes what "
        "is still queued): past it the recorder is stopped and the run fails (default 60)",
    )
    s.add_argument(
        "--profile",
        choices=PROFILES,
        default="open",
        help="open (default: plain TCP, no authentication, for local simulation) or secure "
        "(TLS, every session authenticated, the router enforces a default-deny ACL)",
    )
    s.add_argument(
        "--certs",
        default="certs",
        help="secure: credentials directory made by `qddhand certs init` (default certs)",
    )
    s.add_argument(
        "--auth",
        choices=AUTHS,
        default="mtls",
        help="secure: mtls (a certificate per service, default) or userpass (passwords)",
    )
    s.add_argument(
        "--view",
        action="store_true",
        help="also start the viewer (`qddhand view`) before the stack: watch the run live in "
        "Foxglove at ws://127.0.0.1:VIEW_PORT (use --clock realtime to watch at the speed "
        "of the hand)",
    )
    s.add_argument(
        "--rt-priority",
        type=cfgmod.fifo_priority_arg,
        metavar="N",
        help="SCHED_FIFO priority of the loops (physics, boards, coordinator), 1-99, with "
        "their memory locked; 0: normal scheduling; one warning line where not permitted "
        "(default: QDD_RT_PRIORITY, else 50 in realtime on a machine with more cores than "
        "the stack's 4 busy loops, 0 on fewer and in lockstep: docs/how-to/run-realtime.md)",
    )
    s.add_argument(
        "--view-port", type=int, default=8765, help="--view: the viewer's port (default 8765)"
    )
    s.add_argument(
        "--serial-boards",
        action="store_true",
        help="run each finger's board as `qddhand board-emulator` behind a pseudo-terminal and "
        "its foc as the bridge to it (`service foc --serial`): the loop passes through the "
        "serial protocol of docs/serial_protocol.md (needs --clock realtime)",
    )
    s.set_defaults(fn=cmd_run)

    s = sub.add_parser(
        "service",
        help="run one service process (what compose.yaml and `qddhand run` start)",
        description="Run one service in the foreground. Options come from flags, QDD_* "
        "environment variables or a --config TOML file, in that order of precedence. "
        "`foc --finger N --serial PORT [--baud B]` is the bridge to finger N's SimpleFOC "
        "board on a serial port (realtime only; docs/serial_protocol.md, "
        "docs/how-to/the-real-hand.md): a missing or busy port, or a board silent for 1 s, "
        "is one error line at start. `board --finger N --serial LINK` is "
        "`qddhand board-emulator --finger "
        "N --pty --link LINK`.",
    )
    s.add_argument("name", choices=SERVICES, help="which service")
    s.add_argument("--finger", type=int, help="finger index (foc, board)")
    s.add_argument(
        "--node-name",
        metavar="NAME",
        help="its node's name in the graph (default: the service's, with the finger: foc0); "
        "the compose service of a renamed node, e.g. a second coordinator",
    )
    cfgmod.add_arguments(s)
    s.set_defaults(fn=cmd_service)

    s = sub.add_parser(
        "view",
        help="watch a running stack (or a replay) live in Foxglove: a read-only WebSocket bridge",
        description="Subscribe to one hand's streams and serve them to Foxglove over its "
        "WebSocket protocol: in the Foxglove app, Open connection > Foxglove WebSocket > "
        "ws://HOST:PORT (subprotocol foxglove.sdk.v1: a client that offers only the older "
        "foxglove.websocket.v1 is refused). The same JSON channels and 3D scene (/tf, "
        "/scene, /desired, /estimate) as `qddhand export --foxglove`; the scene at about "
        "30 Hz, the periodic streams at most --max-hz each. Message log times are the receive "
        "wall-clock time; each message's tick and t_ns are in its JSON. The scene is built "
        "from --scenario, --set and --params: give the running stack's. A replay is watched "
        "the same way (`qddhand replay REC --hand-id ID`, and here --hand-id ID --from "
        "REC). Publishes nothing on Zenoh (the secure profile's viewer "
        "identity may only read). Runs until Ctrl-C; exit 2 with one error: line when the "
        "port is taken, the router cannot be reached or nothing of the hand arrives within "
        "--wait-s.",
    )
    s.add_argument(
        VIEW_FLAGS["view_host"],
        dest="view_host",
        metavar="HOST",
        help="address to serve on [env QDD_VIEW_HOST; default 127.0.0.1; 0.0.0.0: every "
        "interface, unauthenticated]",
    )
    s.add_argument(
        VIEW_FLAGS["view_port"],
        dest="view_port",
        metavar="PORT",
        help="port to serve on [env QDD_VIEW_PORT; default 8765]",
    )
    s.add_argument(
        VIEW_FLAGS["view_max_hz"],
        dest="view_max_hz",
        metavar="HZ",
        help="most messages per wall second forwarded per periodic stream (rotor, encoders, "
        "commands, truth, coordinator state; 0: all) [env QDD_VIEW_MAX_HZ; default 100]",
    )
    s.add_argument(
        VIEW_FLAGS["startup_timeout_s"],
        dest="startup_timeout_s",
        metavar="S",
        help="give up when no message of the hand arrives within this many seconds "
        f"[env QDD_STARTUP_TIMEOUT_S; default {VIEW_WAIT_S:g}]",
    )
    s.add_argument(
        "--from",
        dest="scene_from",
        metavar="REC",
        help="draw the scene from recording REC's hand parameters and scenario (watching "
        "`qddhand replay REC`) instead of --scenario/--set/--params; REC may be a split "
        "recording's directory",
    )
    cfgmod.add_arguments(s, names=(*TOOL_OPTIONS, "scenario", "set", "params", "log_level"))
    s.set_defaults(fn=cmd_view)

    s = sub.add_parser(
        "scenarios",
        help="list the scenarios, one line each",
        description="List the packaged scenarios (scenarios/*.toml) with their one-line "
        "description. Run one with `qddhand run NAME`.",
    )
    s.set_defaults(fn=cmd_scenarios)

    s = sub.add_parser(
        "params",
        help="print the hand parameters (the paper's hand, or FILE) and derived values",
        description="Print the hand parameters as JSON: the paper's hand by default, or FILE "
        "(a TOML file overriding any of them, or a packaged hand's name such as "
        "three_finger), plus derived values (K_t, torque limit).",
    )
    s.add_argument("file", nargs="?", help="hand parameter TOML file or packaged hand name")
    s.set_defaults(fn=cmd_params)

    s = sub.add_parser(
        "health",
        help="check that a service of a running stack is alive and its loop runs (healthcheck)",
        description="Exit 0 when SERVICE's liveliness token is present and it published "
        "health within --timeout seconds; 1 otherwise.",
    )
    s.add_argument("name", help="service instance name, e.g. router, physics, foc0")
    s.add_argument("--timeout", type=float, default=3.0, help="seconds to wait (default 3)")
    cfgmod.add_arguments(s, names=TOOL_OPTIONS)
    s.set_defaults(fn=cmd_health)

    s = sub.add_parser(
        "status",
        help="live table of a running stack's services (loop rate, jitter, misses, faults)",
        description="Follow one hand's health messages, liveliness tokens and fault events and "
        "show a table per service: state, alive, loop rate, period p50/p99/max, deadline misses, "
        "rejected messages, queue drops, age of the last health message, last fault. The hand "
        "of --scenario (or --params) gives physics, one foc per finger and the coordinator a "
        "row from the start. Refreshes until Ctrl-C; --once prints one table (exit 1 if "
        "nothing answers).",
    )
    s.add_argument("--once", action="store_true", help="print one table and exit")
    s.add_argument("--interval", type=float, default=0.5, help="refresh period, s (default 0.5)")
    # the hand's services have rows from the start: one foc per finger of its hand
    cfgmod.add_arguments(s, names=(*TOOL_OPTIONS, "scenario", "params"))
    s.set_defaults(fn=cmd_status)

    from qddhand.batch import add_command as add_batch
    from qddhand.board_emulator_command import add_command as add_board_emulator
    from qddhand.certs_command import add_command as add_certs
    from qddhand.compose_command import add_command as add_compose
    from qddhand.control import add_command as add_control
    from qddhand.force_plot import add_command as add_force_plot
    from qddhand.graph_command import add_command as add_graph
    from qddhand.node_command import add_command as add_node
    from qddhand.recorder.cli import add_commands

    add_control(sub, TOOL_OPTIONS)
    add_certs(sub)
    add_compose(sub)
    add_graph(sub)
    add_node(sub)
    add_batch(sub)
    add_force_plot(sub)
    add_board_emulator(sub)
    add_commands(sub)  # info, digest, export, recover, replay, resim, plot
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ServiceError, RecordingError, ScenarioError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `qddhand params | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
