"""``qddhand control``: the operator steers a running stack through the coordinator's
control queryable (stop, a new task, live gains). Exit 0 accepted, 1 refused, 2 no answer."""

from __future__ import annotations

import argparse

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.services.errors import ConfigError, ServiceError
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.config import ServiceConfig


def _params(items: list[str] | None) -> dict[str, float]:
    out = {}
    for it in items or ():
        k, sep, v = it.partition("=")
        try:
            out[k] = float(v)
        except ValueError:
            sep = ""
        if not sep or not k:
            raise ConfigError(f"{it!r}: expected KEY=NUMBER, e.g. k_x=200")
    return out


def request(cfg: ServiceConfig, req: m.ControlRequest, timeout_s: float) -> m.ControlReply:
    """Send one request; the coordinator's reply (ServiceError when none comes)."""
    with open_session(cfg) as session:
        for r in session.get(keys.control(cfg.hand_id), payload=req.encode(), timeout=timeout_s):
            if r.ok is None:
                raise ServiceError(f"the coordinator answered with an error: {r.err}")
            try:
                return m.ControlReply.decode(r.ok.payload.to_bytes())
            except ProtoError as e:
                raise ServiceError(f"malformed reply from the coordinator: {e}") from None
    raise ServiceError(
        f"no coordinator of hand {cfg.hand_id} answered within {timeout_s:g} s "
        "(is the stack running, and in the secure profile: is this the operator identity?)"
    )


def cmd_control(a: argparse.Namespace) -> int:
    cfg = cfgmod.resolve("operator", a)
    req = m.ControlRequest(
        tick=0,
        t_ns=0,
        op=a.action.replace("-", "_"),
        task=getattr(a, "task", ""),
        finger=getattr(a, "finger", -1),
        params=_params(getattr(a, "params", None)),
    )
    try:
        req = m.ControlRequest.decode(req.encode())  # the contract's checks, as a user error
    except ProtoError as e:
        raise ConfigError(str(e)) from None
    reply = request(cfg, req, a.timeout)
    print(f"{'accepted' if reply.accepted else 'refused'}: {reply.reason}")
    return 0 if reply.accepted else 1


def add_command(sub: argparse._SubParsersAction, options: tuple[str, ...]) -> None:
    p = sub.add_parser(
        "control",
        help="steer a running stack: stop, set a task, change gains live",
        description="Send one request to the coordinator's control queryable as the operator "
        "and print its answer. Exit 0 accepted, 1 refused (the reason is printed), 2 error.",
    )
    acts = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = acts.add_parser("stop", help="zero torque on every finger until a new task is set")
    s = acts.add_parser(
        "set-task",
        help="start a task (re-arms tripped foc watchdogs)",
        description="Start task TASK (e.g. hold, press) with numeric parameters KEY=VALUE.",
    )
    s.add_argument("task", help="task kind, e.g. hold or press")
    s.add_argument("params", nargs="*", metavar="KEY=VALUE", help="numeric task parameters")
    s = acts.add_parser(
        "set-gains",
        help="change stiffness/damping live",
        description="Cartesian tasks: k_x k_y (N/m), b_x b_y (N s/m); joint-space tasks: "
        "k1 k2 (N m/rad), b1 b2 (N m s/rad).",
    )
    s.add_argument("params", nargs="+", metavar="KEY=VALUE", help="e.g. k_x=200 b_x=2")
    s.add_argument("--finger", type=int, default=-1, help="finger index (default: every finger)")
    for s in acts.choices.values():
        s.add_argument("--timeout", type=float, default=3.0, help="seconds to wait (default 3)")
        cfgmod.add_arguments(s, names=options)
        s.set_defaults(fn=cmd_control)
