"""``qddhand``: the one command of the project. Every subcommand has ``--help``.

User mistakes (bad flags, unknown scenario, bad file) print one ``error:`` line and exit
non-zero; they never print a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from recorder.errors import RecordingError
from scenarios.errors import ScenarioError
from services.errors import ServiceError
from services.shell import config as cfgmod
from services.shell.security.profile import AUTHS, PROFILES

SERVICES = ("router", "physics", "foc", "coordinator", "recorder")
# the service options a client tool takes (which stack, and how to authenticate to it)
TOOL_OPTIONS = ("hand_id", "connect", "profile", "certs", "auth", "identity")


def _service_body(name: str) -> Callable:
    if name == "router":
        from services.router.service import body
    elif name == "physics":
        from services.physics.service import body
    elif name == "foc":
        from services.foc.service import body
    elif name == "coordinator":
        from services.coordinator.service import body
    else:
        from recorder.service import body
    return body


def cmd_service(a: argparse.Namespace) -> int:
    from services.shell.runner import run_service

    cfg = cfgmod.resolve(a.name, a, finger=a.finger)
    body = _service_body(a.name)
    return run_service(cfg, lambda bus, log: body(cfg, bus, log), router=a.name == "router")


def cmd_run(a: argparse.Namespace) -> int:
    from qddhand import launcher
    from qddhand.scenario_check import check_scenario
    from services.shell.params import hand_params

    sets = tuple(a.set or ())
    overrides = dict(s.split("=", 1) for s in sets if "=" in s)
    check_scenario(a.scenario, overrides, hand_params(cfgmod.resolve("operator")))
    bad = [s for s in sets if "=" not in s]
    if bad:
        raise ServiceError(f"--set {bad[0]!r}: expected KEY=VALUE")
    opts = launcher.RunOptions(
        scenario=a.scenario,
        hand_id=a.hand_id,
        port=a.port,
        clock=a.clock,
        seed=a.seed,
        sets=sets,
        record=not a.no_record,
        record_path=a.record_path or "",
        log_dir=a.log_dir or "",
        timeout_s=a.timeout_s,
        profile=a.profile,
        certs=a.certs,
        auth=a.auth,
    )
    print(f"running scenario {a.scenario} (clock {a.clock}, seed {a.seed})")
    res = launcher.run(opts)
    if res.verdict is not None:
        v = res.verdict
        print(f"verdict: {'PASS' if v.passed else 'FAIL'} - {v.reason}")
        for k, val in sorted(v.metrics.items()):
            print(f"  {k} = {val:.6g}")
    if res.record_path:
        print(f"recording: {res.record_path}")
    print(f"logs: {res.log_dir}/")
    return res.code


def cmd_scenarios(a: argparse.Namespace) -> int:
    from scenarios.loader import list_scenarios

    rows = list_scenarios()
    width = max((len(n) for n, _ in rows), default=4)
    for name, desc in rows:
        print(f"{name:<{width}}  {desc}")
    return 0


def cmd_params(a: argparse.Namespace) -> int:
    from hand_model.errors import HandModelError
    from hand_model.params import load_params

    try:
        p = load_params(a.file)
    except HandModelError as e:
        raise ServiceError(str(e)) from None
    d = p.to_dict()
    d["derived"] = {
        "kt_nm_per_a": p.motor.kt_nm_per_a,
        "torque_limit_nm": p.motor.torque_limit_nm,
        "max_voltage_v": p.motor.max_voltage_v,
    }
    print(json.dumps(d, indent=2))
    return 0


def cmd_health(a: argparse.Namespace) -> int:
    from qddhand.probe import check_health

    cfg = cfgmod.resolve("probe", a)
    ok, detail = check_health(cfg, a.name, a.timeout)
    print(detail)
    return 0 if ok else 1


def cmd_status(a: argparse.Namespace) -> int:
    from qddhand.status import status

    return status(cfgmod.resolve("probe", a), a.once, a.interval)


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
        description="Start router, physics, foc per finger, coordinator and recorder as local "
        "processes, run SCENARIO in lockstep, print the verdict and the recording's path. "
        "Exit 0 on a passed verdict, 1 on a failed one, 2 on an error.",
    )
    s.add_argument("scenario", help="scenario name (see `qddhand scenarios`) or TOML path")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key")
    s.add_argument("--clock", choices=cfgmod.CLOCKS, default="lockstep", help="clock mode")
    s.add_argument("--hand-id", default="h0", help="hand id, the key prefix (default h0)")
    s.add_argument(
        "--port", type=int, default=0, help="router port on 127.0.0.1 (default: a free one)"
    )
    s.add_argument("--no-record", action="store_true", help="do not record the session")
    s.add_argument("--record-path", help="MCAP path (default recordings/DATE_SCENARIO_HAND.mcap)")
    s.add_argument("--log-dir", help="directory for the services' logs (default logs/...)")
    s.add_argument("--timeout-s", type=float, default=10.0, help="longest wait for one message")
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
    s.set_defaults(fn=cmd_run)

    s = sub.add_parser(
        "service",
        help="run one service process (what compose.yaml and `qddhand run` start)",
        description="Run one service in the foreground. Options come from flags, QDD_* "
        "environment variables or a --config TOML file, in that order of precedence.",
    )
    s.add_argument("name", choices=SERVICES, help="which service")
    s.add_argument("--finger", type=int, help="finger index (foc only)")
    cfgmod.add_arguments(s)
    s.set_defaults(fn=cmd_service)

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
        "(a TOML file overriding any of them), plus derived values (K_t, torque limit).",
    )
    s.add_argument("file", nargs="?", help="hand parameter TOML file")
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
        "rejected messages, queue drops, age of the last health message, last fault. Refreshes "
        "until Ctrl-C; --once prints one table (exit 1 if nothing answers).",
    )
    s.add_argument("--once", action="store_true", help="print one table and exit")
    s.add_argument("--interval", type=float, default=0.5, help="refresh period, s (default 0.5)")
    cfgmod.add_arguments(s, names=TOOL_OPTIONS)
    s.set_defaults(fn=cmd_status)

    from qddhand.batch import add_command as add_batch
    from qddhand.certs_command import add_command as add_certs
    from qddhand.control import add_command as add_control
    from qddhand.force_plot import add_command as add_force_plot
    from recorder.cli import add_commands

    add_control(sub, TOOL_OPTIONS)
    add_certs(sub)
    add_batch(sub)
    add_force_plot(sub)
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
