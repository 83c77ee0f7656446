"""`qddhand run`: the stack of compose.yaml as local OS processes, one scenario, one verdict.

Starts the router, waits until it accepts connections, (with ``view``) starts the viewer
and waits until it serves, starts every other service with the environment compose.yaml
gives it, follows the run through an operator Zenoh session (verdict and events), and stops
everything at the end (the unattached services, router and viewer, are not waited for).
Whatever happens (a service crash, Ctrl-C, SIGTERM) no process is left behind: children are
in their own process groups, receive SIGTERM then SIGKILL, and stop by themselves when the
launcher dies (``QDD_PARENT_PID``, watched by each service's alarm thread).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import zenoh

from proto import keys
from proto import messages as m
from proto.errors import ProtoError
from qddhand.topology import ServiceSpec, load_topology
from services.errors import ServiceError
from services.shell.bus import open_session, zenoh_config
from services.shell.config import ServiceConfig, resolve

EXIT_PASS, EXIT_FAIL, EXIT_ERROR = 0, 1, 2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclasses.dataclass
class RunOptions:
    scenario: str
    hand_id: str = "h0"
    port: int = 0
    clock: str = "lockstep"
    seed: int = 0
    sets: tuple[str, ...] = ()
    record: bool = True
    record_path: str = ""
    log_dir: str = ""
    timeout_s: float = 10.0
    quiet: bool = False
    profile: str = "open"  # or secure: TLS, authentication and the router's ACL
    certs: str = "certs"
    auth: str = "mtls"
    view: bool = False  # also the viewer (compose profile `view`): live Foxglove
    view_port: int = 8765
    serial_boards: bool = False  # boards emulated behind serial lines (compose profile `serial`)
    stop: threading.Event | None = None  # set: stop the stack, as SIGINT would (batch threads)


@dataclasses.dataclass
class RunResult:
    code: int
    verdict: m.Verdict | None
    events: list[m.Event]
    record_path: str
    log_dir: str
    failed: str = ""


class Stack:
    """The running processes of one stack; ``stop()`` is idempotent and kills everything."""

    def __init__(self, env: Mapping[str, str], log_dir: Path) -> None:
        self.env = dict(env)
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, spec: ServiceSpec) -> subprocess.Popen:
        cmd = list(spec.command)
        if cmd[0] == "qddhand":
            cmd = [sys.executable, "-m", "qddhand", *cmd[1:]]
        env = {
            **self.env,
            **spec.environment,
            "PYTHONUNBUFFERED": "1",
            "QDD_PARENT_PID": str(os.getpid()),  # services stop if the launcher dies
        }
        log = open(self.log_dir / f"{spec.name}.log", "wb")  # noqa: SIM115 (owned by Popen)
        p = subprocess.Popen(
            cmd,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            process_group=0,
        )
        log.close()
        self.procs[spec.name] = p
        return p

    def stop(self, grace_s: float = 2.0) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``. The recorder and the router go last (with
        a grace of their own), so that what the others say on their way out (a final
        zero-torque command, a ``stop`` event) is still recorded."""
        last = [n for n in ("recorder", "router") if n in self.procs]
        first = [n for n in self.procs if n not in last]
        for group in (first, last):
            deadline = time.monotonic() + grace_s
            for n in group:
                if self.procs[n].poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(self.procs[n].pid, signal.SIGTERM)
            for n in group:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.procs[n].wait(timeout=max(0.0, deadline - time.monotonic()))
        for p in self.procs.values():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)  # the whole group, even if the leader exited
            p.wait()

    def tail(self, name: str, n: int = 8) -> str:
        try:
            lines = (self.log_dir / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in lines[-n:])


def _check_view_port(port: int) -> None:
    """ServiceError unless 127.0.0.1:``port`` can be bound (else waiting for the viewer to
    listen there would take whoever holds it for the viewer)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            raise ServiceError(
                f"cannot serve Foxglove on 127.0.0.1:{port}: {e.strerror or e} (another "
                "viewer? choose another --view-port)"
            ) from None


def _wait_port(stack: Stack, name: str, port: int, timeout_s: float) -> None:
    """Until service ``name`` listens on 127.0.0.1:``port``; ServiceError (with its last log
    line) if it exits first or times out."""
    proc = stack.procs[name]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            said = re.search(r'msg="([^"]*)"', stack.tail(name, 1))  # its error, logfmt
            raise ServiceError(
                f"{name} exited with code {proc.returncode} at start-up"
                + (f": {said.group(1)}" if said else "")
            )
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.02)
    raise ServiceError(f"{name} did not listen on 127.0.0.1:{port} within {timeout_s:g} s")


def _wait_file(stack: Stack, name: str, path: Path, timeout_s: float) -> None:
    """Until service ``name`` has made ``path``; ServiceError if it exits first or times out."""
    proc = stack.procs[name]
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if proc.poll() is not None:
            raise ServiceError(f"{name} exited with code {proc.returncode} at start-up")
        if time.monotonic() > deadline:
            raise ServiceError(f"{name} did not make {path} within {timeout_s:g} s")
        time.sleep(0.02)


class Operator:
    """The launcher's own Zenoh session (the operator identity): follows the verdict and
    events of one hand."""

    def __init__(self, cfg: ServiceConfig, on_event: Callable[[m.Event], None]) -> None:
        hand_id = cfg.hand_id
        self.session = open_session(cfg)
        self.verdict: m.Verdict | None = None
        self.events: list[m.Event] = []
        self.done = threading.Event()
        self._on_event = on_event
        self.session.declare_subscriber(keys.verdict(hand_id), self._verdict)
        self.session.declare_subscriber(f"{keys.hand(hand_id)}/event/*", self._event)

    def _verdict(self, s: zenoh.Sample) -> None:
        with contextlib.suppress(ProtoError):
            self.verdict = m.Verdict.decode(s.payload.to_bytes())
            self.done.set()

    def _event(self, s: zenoh.Sample) -> None:
        with contextlib.suppress(ProtoError):
            e = m.Event.decode(s.payload.to_bytes())
            self.events.append(e)
            self._on_event(e)

    def close(self) -> None:
        self.session.close()


def run(opts: RunOptions, out: Callable[[str], None] = print) -> RunResult:
    """Run one scenario on a fresh local stack; returns the outcome (never leaves processes)."""
    if opts.view:
        _check_view_port(opts.view_port)
    port = opts.port or free_port()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    tag = f"{stamp}_{Path(opts.scenario).stem}_{opts.hand_id}"
    log_dir = Path(opts.log_dir or f"logs/{tag}")
    log_dir.mkdir(parents=True, exist_ok=True)
    record_path = opts.record_path or (f"recordings/{tag}.mcap" if opts.record else "")
    env = {
        **os.environ,
        "QDD_HAND_ID": opts.hand_id,
        "QDD_SCENARIO": opts.scenario,
        "QDD_CLOCK": opts.clock,
        "QDD_SEED": str(opts.seed),
        "QDD_SET": ";".join(opts.sets),
        "QDD_PORT": str(port),
        "QDD_RECORD": "true" if opts.record else "false",
        "QDD_RECORD_PATH": str(Path(record_path).resolve()) if record_path else "",
        "QDD_TIMEOUT_S": str(opts.timeout_s),
        "QDD_PROFILE": opts.profile,
        "QDD_CERTS": str(Path(opts.certs).resolve()),
        "QDD_AUTH": opts.auth,
        "QDD_VIEW_PORT": str(opts.view_port),
    }
    if opts.serial_boards:  # each board's pseudo-terminal, linked in the log directory
        env["QDD_SERIAL_BOARDS"] = "true"
        for f in range(2):
            env[f"QDD_SERIAL{f}"] = str((log_dir / f"board{f}.pty").resolve())
    op_cfg = resolve("operator", env={**env, "QDD_CONNECT": f"tcp/127.0.0.1:{port}"})
    for router in (True, False):  # the credentials are checked before anything starts
        zenoh_config(op_cfg, router)
    profiles = ("view",) * opts.view + ("serial",) * opts.serial_boards
    topo = load_topology(env, profiles=profiles)
    if not opts.record:
        topo.pop("recorder", None)
    stack = Stack(env, log_dir)
    say = (lambda s: None) if opts.quiet else out
    interrupted: list[int] = []
    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {
            sig: signal.signal(sig, lambda n, f: interrupted.append(n))
            for sig in (signal.SIGINT, signal.SIGTERM)
        }
    operator = None
    failed = ""
    try:
        stack.start(topo["router"])
        _wait_port(stack, "router", port, 10.0)
        operator = Operator(op_cfg, lambda e: say(f"  [{e.source}] {e.kind}: {e.detail}"))
        if "viewer" in topo:  # subscribed once it serves, before any other service starts
            stack.start(topo["viewer"])
            _wait_port(stack, "viewer", opts.view_port, 30.0)
            say(f"viewer: open ws://127.0.0.1:{opts.view_port} in Foxglove")
        for name, spec in topo.items():  # what the others open at start comes first
            if spec.ready_file and name not in stack.procs:
                stack.start(spec)
                _wait_file(stack, name, Path(spec.ready_file), 30.0)
        for name, spec in topo.items():
            if name not in stack.procs:
                stack.start(spec)
        link = "tls" if opts.profile == "secure" else "tcp"
        say(f"stack up on {link}/127.0.0.1:{port} (hand {opts.hand_id}), logs in {log_dir}/")
        finals = [n for n, spec in topo.items() if spec.attach]
        while not interrupted:
            if opts.stop is not None and opts.stop.is_set():
                interrupted.append(signal.SIGINT)
                break
            codes = {n: stack.procs[n].poll() for n in finals}
            bad = [n for n, c in codes.items() if c not in (None, 0)]
            if bad and not failed:
                failed = bad[0]
                if opts.clock != "realtime" or failed == "physics":
                    break  # lockstep cannot go on without a participant
                # realtime: the safety chain takes over; the others run to the end
                say(f"  service {failed} exited with code {codes[failed]}; the others go on")
            if all(c is not None for c in codes.values()):
                break
            time.sleep(0.05)
        if not failed and not interrupted:
            operator.done.wait(2.0)  # the verdict may still be in flight
    finally:
        stack.stop()
        if operator is not None:
            operator.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    verdict = operator.verdict if operator else None
    events = operator.events if operator else []
    if interrupted:
        say(f"interrupted by {signal.Signals(interrupted[0]).name}: stack stopped")
        return RunResult(EXIT_ERROR, verdict, events, record_path, str(log_dir), "interrupted")
    if failed:
        code = stack.procs[failed].returncode
        out(f"error: service {failed} exited with code {code}; end of {log_dir}/{failed}.log:")
        out(stack.tail(failed))
        return RunResult(EXIT_ERROR, verdict, events, record_path, str(log_dir), failed)
    if verdict is None:
        out("error: the run ended without a verdict")
        return RunResult(EXIT_ERROR, None, events, record_path, str(log_dir), "no verdict")
    return RunResult(
        EXIT_PASS if verdict.passed else EXIT_FAIL, verdict, events, record_path, str(log_dir)
    )
