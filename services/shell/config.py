"""Service configuration from flags, environment and a TOML file — declared once.

Precedence: command-line flag > environment variable (``QDD_<NAME>``) > config file
(``--config FILE`` / ``QDD_CONFIG``, a TOML table of the same names) > default.
Everything is validated at start-up; an invalid value raises :class:`ConfigError` naming the
option, the source it came from and what is accepted.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from qddhand.hand_model.params import MAX_FINGERS
from qddhand.proto import keys
from qddhand.proto.errors import ProtoError
from qddhand.proto.keys import check_hand_id
from qddhand.services.errors import ConfigError
from qddhand.services.shell.pacer import auto_rt_priority
from qddhand.services.shell.stamps import STAMP_CLOCKS
from qddhand.services.shell.topology import service_graph

ENV_PREFIX = "QDD_"
CLOCKS = ("lockstep", "realtime")
MODES = ("auto", "client", "peer")


def _endpoints(s: str) -> tuple[str, ...]:
    eps = tuple(e.strip() for e in s.split(",") if e.strip())
    for e in eps:
        if not re.match(r"^(tcp|udp|tls|quic|unixsock-stream)/\S+$", e):
            raise ValueError(f"{e!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447")
    return eps


def _hand_id(s: str) -> str:
    try:
        return check_hand_id(s)
    except ProtoError as e:
        raise ValueError(str(e)) from None


def _choice(*choices: str) -> Callable[[str], str]:
    def parse(s: str) -> str:
        if s not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}")
        return s

    return parse


def _positive(kind: type) -> Callable[[str], Any]:
    def parse(s: str) -> Any:
        v = kind(s)
        if not 0 < v < 1e6:
            raise ValueError("must be > 0 and finite")
        return v

    return parse


def _nice(s: str) -> str:
    """``auto`` or a niceness increment in [0, 19]."""
    if s != "auto" and not 0 <= int(s) <= 19:
        raise ValueError("must be auto or an integer from 0 to 19")
    return s


def _spin(s: str) -> str:
    """``auto`` or a number of µs in [0, 1000]."""
    if s != "auto":
        v = float(s)
        if not 0 <= v <= 1000:
            raise ValueError("must be auto or a number of µs in [0, 1000]")
    return s


def fifo_priority(s: str) -> int:
    """A SCHED_FIFO priority in [0, 99] (0: normal scheduling)."""
    if not s.strip().isdigit() or int(s) > 99:
        raise ValueError(f"{s!r} must be an integer from 0 (normal scheduling) to 99")
    return int(s)


def _rt_priority(s: str) -> str:
    """``auto`` or a :func:`fifo_priority`."""
    return s if s == "auto" else str(fifo_priority(s))


def fifo_priority_arg(s: str) -> int:
    """:func:`fifo_priority` as an argparse ``type`` (its message as the error)."""
    try:
        return fifo_priority(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _sets(s: str) -> tuple[str, ...]:
    items = tuple(x.strip() for x in s.split(";") if x.strip())
    for x in items:
        if "=" not in x:
            raise ValueError(f"{x!r} is not key=value")
    return items


def _port(s: str) -> int:
    v = int(s)
    if not 0 <= v <= 65535:
        raise ValueError("must be a TCP port, 0 to 65535 (0: any free one)")
    return v


def _limit(s: str) -> float:
    """A limit (a rate in Hz, a size, a duration), >= 0 (0: none)."""
    v = float(s)
    if not 0 <= v < 1e6:
        raise ValueError("must be >= 0 and finite (0: no limit)")
    return v


def _bool(s: str) -> bool:
    low = str(s).lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise ValueError("must be true or false")


@dataclasses.dataclass(frozen=True)
class Option:
    name: str
    parse: Callable[[str], Any]
    default: Any
    help: str


OPTIONS: tuple[Option, ...] = (
    Option("hand_id", _hand_id, "h0", "hand id: every stream lives under hand/{id}/"),
    Option("connect", _endpoints, ("tcp/127.0.0.1:7447",), "Zenoh endpoint(s), comma-separated"),
    Option(
        "router_links",
        _endpoints,
        (),
        "router: other routers' endpoints it links to (a mesh of routers, one per host), "
        "comma-separated; it still listens on --connect (docs/deployment.md)",
    ),
    Option(
        "mode",
        _choice(*MODES),
        "auto",
        "Zenoh session mode: client (via the router), peer (direct links, found through the "
        "router), auto (peer for the loop services and the viewer in the open profile, else "
        "client)",
    ),
    Option("zenoh_config", str, "", "extra Zenoh JSON5 config file (default: the packaged one)"),
    Option("profile", _choice("open", "secure"), "open", "open, or secure: TLS, auth and ACL"),
    Option("certs", str, "certs", "secure: credentials directory (`qddhand certs init DIR`)"),
    Option("auth", _choice("mtls", "userpass"), "mtls", "secure: client certificates or passwords"),
    Option("identity", str, "", "secure: identity to authenticate as (default: the service's)"),
    Option(
        "acl_hands",
        lambda s: tuple(_hand_id(x.strip()) for x in s.split(",") if x.strip()),
        (),
        "secure: the hand ids of a stack whose identities are per hand (comma-separated): "
        "the router grants NAME.ID rights on hand/ID/ only, and a service of hand ID "
        "authenticates as NAME.ID (default: none, one identity per service for every hand)",
    ),
    Option("clock", _choice(*CLOCKS), "lockstep", "lockstep (physics is the clock) or realtime"),
    Option(
        "stamp_clock",
        _choice(*STAMP_CLOCKS),
        "monotonic",
        "realtime: the clock of every t_ns stamp and freshness check, monotonic (one "
        "computer) or realtime (CLOCK_REALTIME: computers synchronised by PTP or chrony; "
        "docs/deployment.md)",
    ),
    Option("scenario", str, "press", "scenario name (see `qddhand scenarios`) or a TOML path"),
    Option("seed", int, 0, "random seed of the scenario's randomised ranges"),
    Option("set", _sets, (), "scenario overrides key=value, ';'-separated"),
    Option(
        "params",
        str,
        "",
        "hand parameter TOML file or packaged hand name (default: the scenario's `hand`, "
        "else the paper's two-finger hand)",
    ),
    Option("record", _bool, True, "physics waits for the recorder before the first tick"),
    Option(
        "episodes",
        _bool,
        False,
        "lockstep: serve episodes (qddhand.gym): one fresh session per request on "
        "hand/{id}/episode, each under hand id {id}-eN, in this same process",
    ),
    Option("record_dir", str, "recordings", "directory for the recorder's MCAP files"),
    Option("record_path", str, "", "exact MCAP output path (overrides record_dir)"),
    Option(
        "split_size_mb",
        _limit,
        0.0,
        "recorder: split the recording into files of about this many MB (10^6 bytes): "
        "REC.mcap becomes the directory REC/ of REC_0.mcap, REC_1.mcap, ... (0: one file)",
    ),
    Option(
        "split_duration_s",
        _limit,
        0.0,
        "recorder: split the recording every this many seconds of session time (control "
        "time in lockstep), as split_size_mb (0: one file)",
    ),
    Option("timeout_s", _positive(float), 10.0, "longest wait for any one message"),
    Option("connect_timeout_s", _positive(float), 10.0, "longest wait for the router to answer"),
    Option("startup_timeout_s", _positive(float), 30.0, "longest wait for every participant"),
    Option("health_hz", _positive(float), 4.0, "health messages per second"),
    Option(
        "truth_every",
        _positive(int),
        1,
        "physics publishes (and so records) ground truth every N ticks; its judge sees all",
    ),
    # 10: the recorder off the lockstep chain's CPU, measured in bench/lockstep_rtf (RTF +11 %)
    Option(
        "nice",
        _nice,
        "auto",
        "niceness added at start, 0-19 (auto: 10 for the recorder and the viewer, which no "
        "loop waits for, so the loops get the CPU first, unless the loops run SCHED_FIFO; 0 "
        "for the others)",
    ),
    Option(
        "rt_priority",
        _rt_priority,
        "auto",
        "SCHED_FIFO priority of a loop service's loop thread, 1-99, its other threads one "
        "below, and its memory locked (auto: 50 in realtime on a machine with more cores than "
        "the stack's 4 busy loops, else 0; 0: normal scheduling); without permission "
        "(CAP_SYS_NICE or an rtprio limit) one log line and normal scheduling",
    ),
    Option("cpus", str, "", "a loop service's CPU affinity, comma-separated CPU numbers"),
    Option(
        "spin_us",
        _spin,
        "auto",
        "realtime: busy-wait before each deadline, µs (auto: 150 with more usable cores "
        "than the stack's 4 busy loops, else none)",
    ),
    Option("watchdog_s", _positive(float), 0.05, "realtime: foc's command watchdog"),
    # 100 ms: twice the worst loop stall seen on a loaded 2-core VM (bench/realtime_jitter)
    Option(
        "stale_s",
        _positive(float),
        0.1,
        "realtime: longest gap in a finger's readings the coordinator accepts",
    ),
    Option(
        "serial",
        str,
        "",
        "foc: the serial port of the finger's SimpleFOC board (or of `qddhand board-emulator`): "
        "run as its bridge (realtime only); empty: simulate the board in-process. board: the "
        "symlink it makes to its pseudo-terminal",
    ),
    Option("baud", _positive(int), 921600, "foc --serial: the board's baud rate (8N1)"),
    Option(
        "serial_mode",
        _choice("ascii", "binary"),
        "ascii",
        "foc --serial: the board's readings as SimpleFOC monitor lines (ascii, a stock sketch) "
        "or COBS/CRC-16 telemetry frames (binary; docs/serial_protocol.md)",
    ),
    Option(
        "serial_boards",
        _bool,
        False,
        "physics: the boards are `qddhand board-emulator` processes behind serial lines: take "
        "the applied torques from them (finger/N/board), not from the foc bridges",
    ),
    Option("view_host", str, "127.0.0.1", "viewer: address its Foxglove WebSocket server binds"),
    Option("view_port", _port, 8765, "viewer: port of its Foxglove WebSocket server"),
    # 100 Hz: the viewer's measured cost (bench/view_cost); Foxglove's plots need no more
    Option(
        "view_max_hz",
        _limit,
        100.0,
        "viewer: most messages per second (wall clock) it forwards per periodic stream "
        "(rotor, encoder, command, truth, coordinator state); 0: all",
    ),
    Option("log_level", _choice("debug", "info", "warning", "error"), "info", "log level"),
    Option(
        "graph",
        str,
        "",
        "the graph the service runs in, as JSON (what `qddhand run` and `qddhand compose` "
        "pass; see `qddhand graph`); empty: compose.yaml's",
    ),
)
_BY_NAME = {o.name: o for o in OPTIONS}


@dataclasses.dataclass(frozen=True)
class ServiceConfig:
    """The validated configuration of one service process."""

    service: str
    finger: int | None
    hand_id: str
    connect: tuple[str, ...]
    router_links: tuple[str, ...]
    mode: str
    zenoh_config: str
    profile: str
    certs: str
    auth: str
    identity: str
    acl_hands: tuple[str, ...]
    clock: str
    stamp_clock: str
    scenario: str
    seed: int
    set: tuple[str, ...]
    params: str
    record: bool
    episodes: bool
    record_dir: str
    record_path: str
    split_size_mb: float
    split_duration_s: float
    timeout_s: float
    connect_timeout_s: float
    startup_timeout_s: float
    health_hz: float
    truth_every: int
    nice: int
    rt_priority: int
    cpus: str
    spin_us: str
    watchdog_s: float
    stale_s: float
    serial: str
    baud: int
    serial_mode: str
    serial_boards: bool
    view_host: str
    view_port: int
    view_max_hz: float
    log_level: str
    graph: str
    sources: Mapping[str, str] = dataclasses.field(default_factory=dict, compare=False)

    @property
    def name(self) -> str:
        """The service instance name (``foc0`` for ``foc --finger 0``)."""
        return f"{self.service}{self.finger}" if self.finger is not None else self.service

    def overrides(self) -> dict[str, str]:
        """The ``--set`` overrides as a dict."""
        return dict(x.split("=", 1) for x in self.set)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("sources")
        return d


def add_arguments(parser: argparse.ArgumentParser, names: Sequence[str] | None = None) -> None:
    """Add the service options as ``--flag`` arguments (default None: unset)."""
    parser.add_argument("--config", help="TOML file of options (env QDD_CONFIG)")
    for o in OPTIONS:
        if names is not None and o.name not in names:
            continue
        flag = "--" + o.name.replace("_", "-")
        shown = ",".join(o.default) if isinstance(o.default, tuple) else o.default
        extra = f" [env {ENV_PREFIX}{o.name.upper()}; default {shown!s}]"
        if o.name == "set":
            parser.add_argument(flag, action="append", metavar="KEY=VALUE", help=o.help + extra)
        else:
            parser.add_argument(flag, help=o.help + extra)


def check_node_name(name: str) -> str:
    """A node's name (it becomes a key segment: health/NAME); ConfigError if it cannot be."""
    try:
        keys.health("h0", name)
    except ProtoError:
        raise ConfigError(
            f"node name {name!r}: must match [a-z][a-z0-9_]{{0,31}} (lower case, digits, _)"
        ) from None
    return name


def realtime_default() -> dict[str, str]:
    """The environment with the realtime clock as the default, for a board on a serial
    line (it runs its own loop); an explicit ``--clock`` or ``QDD_CLOCK`` still decides."""
    return {f"{ENV_PREFIX}CLOCK": "realtime", **os.environ}


def resolve(
    service: str,
    args: argparse.Namespace | None = None,
    env: Mapping[str, str] | None = None,
    finger: int | None = None,
    flags: Mapping[str, str] | None = None,
) -> ServiceConfig:
    """Merge defaults, config file, environment and flags; validate everything. ``flags``:
    option -> the flag a command spells it with, for the errors (default ``--option-name``)."""
    env = os.environ if env is None else env
    args = args or argparse.Namespace()
    raw: dict[str, tuple[Any, str]] = {o.name: (o.default, "default") for o in OPTIONS}
    cfg_path = getattr(args, "config", None) or env.get(ENV_PREFIX + "CONFIG")
    if cfg_path:
        for k, v in _read_file(cfg_path).items():
            if k not in _BY_NAME:
                raise ConfigError(
                    f"{cfg_path}: unknown option {k!r} (known: {', '.join(_BY_NAME)})"
                )
            raw[k] = (v, f"config file {cfg_path}")
    for o in OPTIONS:
        ev = env.get(ENV_PREFIX + o.name.upper())
        if ev is not None and ev != "":
            raw[o.name] = (ev, f"environment {ENV_PREFIX}{o.name.upper()}")
        fv = getattr(args, o.name, None)
        if fv is not None:
            flag = (flags or {}).get(o.name) or "--" + o.name.replace("_", "-")
            raw[o.name] = (";".join(fv) if o.name == "set" else fv, f"flag {flag}")
    values: dict[str, Any] = {}
    for o in OPTIONS:
        v, src = raw[o.name]
        if src == "default":
            values[o.name] = v
            continue
        if isinstance(v, list):  # TOML arrays for connect / set
            v = (";" if o.name == "set" else ",").join(map(str, v))
        try:
            values[o.name] = o.parse(str(v))
        except ValueError as e:
            raise ConfigError(f"invalid {o.name} from {src}: {e}") from None
    if service in ("foc", "board") and (finger is None or not 0 <= finger < MAX_FINGERS):
        # the hand's own count is checked where it is loaded (services.foc.service)
        raise ConfigError(f"{service} needs --finger N (0 to {MAX_FINGERS - 1}, one of the hand's)")
    # the graph's nodes run as peers (direct links) in the open profile: a client viewer has
    # the router forward it every stream (measured on a realtime press: 13% of a core in the
    # router, 0.17 core-s per simulated s more in lockstep); a background node (sched:
    # background: no loop waits for it) gets nice 10 (docs/design.md §3)
    name = f"{service}{finger}" if finger is not None else service
    node = service_graph(values["graph"], None, MAX_FINGERS).nodes.get(name)
    if values["rt_priority"] == "auto":  # realtime loops under FIFO where they fit (§9)
        values["rt_priority"] = auto_rt_priority(values["clock"])
    values["rt_priority"] = int(values["rt_priority"])
    if values["nice"] == "auto":  # FIFO loops come first anyway: a niced recorder would only
        # yield to unrelated work, and fall behind on a busy machine (docs/design.md §9)
        background = node is not None and node.sched == "background"
        values["nice"] = 10 if background and not values["rt_priority"] else 0
    values["nice"] = int(values["nice"])
    if values["mode"] == "auto":
        peer = values["profile"] == "open" and node is not None
        values["mode"] = "peer" if peer else "client"
    sources = {o.name: raw[o.name][1] for o in OPTIONS}
    return ServiceConfig(service=service, finger=finger, sources=sources, **values)


def _read_file(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"config file {path} is not valid TOML: {e}") from None
    return data
