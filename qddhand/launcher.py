"""`qddhand run`: the stack of compose.yaml as local OS processes, one scenario, one verdict
per hand.

Starts the router, waits until it accepts connections, (with ``view``) starts the viewer
and waits until it serves, starts every other service with the environment compose.yaml
gives it, follows the run through an operator Zenoh session (verdict and events), and stops
everything at the end (the unattached services, router and viewer, are not waited for).
Whatever happens (a service crash, Ctrl-C, SIGTERM) no process is left behind: children are
in their own process groups, receive SIGTERM then SIGKILL, and stop by themselves when the
launcher dies (``QDD_PARENT_PID``, watched by each service's alarm thread).

The topology is compose.yaml's expanded
(:func:`qddhand.services.shell.topology.expand`) for the finger count of the hand
parameters the scenario runs with and, with ``hands``, one copy of every service but
the router per hand: each hand has its own physics, boards, coordinator and recording,
is judged on its own and, in lockstep, stops alone when one of its services fails.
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
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import zenoh

from qddhand.node_command import check_node_command
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.errors import RecordingError
from qddhand.recorder.split_set import open_recordings
from qddhand.recorder.splits import check_free, set_dir
from qddhand.recorder.tools import lost, missing_text, stopped_text
from qddhand.services.errors import ServiceError
from qddhand.services.shell.bus import open_session, zenoh_config
from qddhand.services.shell.config import ServiceConfig, resolve
from qddhand.services.shell.deadlines import DeadlineTally, LoopOutcome, loops_of
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.pacer import fifo_permitted
from qddhand.services.shell.params import hand_params
from qddhand.services.shell.topology import (
    SHARED,
    ServiceSpec,
    base_name,
    hand_var,
    load_graph,
    load_topology,
)

EXIT_PASS, EXIT_FAIL, EXIT_ERROR = 0, 1, 2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The longest a hand's recorder may go on once the hand's other services have ended, s: it
#: writes what is still queued (up to 65536 samples, a few seconds when the loops starved
#: it) and waits up to 2 s for the verdict; past this it is stopped and the run fails.
RECORDER_TIMEOUT_S = 60.0
#: When the launcher says it is still waiting for a recorder, s after the loops ended.
RECORDER_NOTICE_S = 5.0
#: Messages the launcher's session holds per followed key between two polls (50 ms apart).
OPERATOR_QUEUE = 4096


@dataclasses.dataclass
class RunOptions:
    """``hands``: several hands on one router (ids; empty: the one hand ``hand_id``)."""

    scenario: str
    hand_id: str = "h0"
    hands: tuple[str, ...] = ()
    port: int = 0
    clock: str = "lockstep"
    stamp_clock: str = ""  # realtime: every service's stamp clock ("": QDD_STAMP_CLOCK's)
    seed: int = 0
    sets: tuple[str, ...] = ()
    record: bool = True
    record_path: str = ""
    split_size_mb: float = 0.0  # > 0: a split recording, files of about this size (splits)
    split_duration_s: float = 0.0  # > 0: a split recording, a file per this much session time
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
    recorder_timeout_s: float = RECORDER_TIMEOUT_S  # a hand's recorder, after its loops ended
    files: tuple[str, ...] = ()  # compose files merged in order (-f; empty: compose.yaml)
    episodes: bool = False  # lockstep services serve episode requests (qddhand.gym)
    hosted: tuple[str, ...] = ()  # graph nodes the caller runs itself (not started here)
    rt_priority: int | None = None  # the loops' SCHED_FIFO priority (None: QDD_RT_PRIORITY's,
    # else auto: 50 in realtime where permitted; 0: normal scheduling; docs/design.md §9)


@dataclasses.dataclass
class HandResult:
    """The outcome of one hand: ``failed`` names what went wrong (a service, ``no
    verdict``, ``interrupted``), empty when it was judged."""

    hand_id: str
    code: int
    verdict: m.Verdict | None
    events: list[m.Event]
    record_path: str
    failed: str = ""
    loops: tuple[LoopOutcome, ...] = ()  # realtime: how its loops kept their deadlines
    lost: tuple[str, ...] = ()  # realtime: messages that never reached its recording


@dataclasses.dataclass
class RunResult:
    """The outcome of a run: with one hand, its own; with several, ``code`` the worst of
    theirs (0 only if every hand passed), ``verdict`` None and each hand in ``hands``."""

    code: int
    verdict: m.Verdict | None
    events: list[m.Event]
    record_path: str
    log_dir: str
    failed: str = ""
    hands: tuple[HandResult, ...] = ()
    rt_priority: int = 0  # the SCHED_FIFO priority the loops were started at (0: normal)


class Stack:
    """The running processes of one stack; ``stop()`` is idempotent and kills everything."""

    def __init__(self, env: Mapping[str, str], log_dir: Path, last: Iterable[str] = ()) -> None:
        """``last``: the base names of the services stopped last (the recorders; the
        router is always among them)."""
        self.env = dict(env)
        self.log_dir = log_dir
        self.last = {*SHARED, *last}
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

    def stop(self, grace_s: float = 2.0, names: Iterable[str] | None = None) -> None:
        """SIGTERM, then SIGKILL after ``grace_s``, to ``names`` (default: every process).
        The recorders and the router go last (with a grace of their own), so that what the
        others say on their way out (a final zero-torque command, a ``stop`` event) is still
        recorded."""
        wanted = None if names is None else set(names)
        mine = [n for n in self.procs if wanted is None or n in wanted]
        last = [n for n in mine if base_name(n) in self.last]
        first = [n for n in mine if n not in last]
        for group in (first, last):
            deadline = time.monotonic() + grace_s
            for n in group:
                if self.procs[n].poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(self.procs[n].pid, signal.SIGTERM)
            for n in group:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.procs[n].wait(timeout=max(0.0, deadline - time.monotonic()))
        for n in mine:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.procs[n].pid, signal.SIGKILL)  # the group, even if its leader exited
            self.procs[n].wait()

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
    events of each hand of ``hands`` and, with ``deadlines`` (realtime), its loops' health.

    Its subscriptions are FIFO channels the launcher's thread drains (:meth:`poll`), not
    Python callbacks on Zenoh's threads: a callback (or the drop of one) that reaches the
    interpreter as it exits aborts the process (``FATAL: exception not rethrown``, seen
    after a script's ``qddhand.Stack`` in CI)."""

    def __init__(
        self,
        cfg: ServiceConfig,
        hands: Sequence[str],
        on_event: Callable[[str, m.Event], None],
        deadlines: bool = False,
        loops: Sequence[str] = (),
    ) -> None:
        self.session = open_session(cfg)
        self.verdicts: dict[str, m.Verdict] = {}
        self.events: dict[str, list[m.Event]] = {h: [] for h in hands}
        self.deadlines = {h: DeadlineTally(loops) for h in hands}
        self._on_event = on_event
        self._subs: list[tuple[Callable[[str, bytes], None], str, zenoh.Subscriber]] = []
        for h in hands:
            self._follow(keys.verdict(h), self._verdict, h)
            self._follow(keys.event_all(h), self._event, h)
            if deadlines:
                self._follow(keys.health_all(h), self._health, h)

    def _follow(self, key: str, fn: Callable[[str, bytes], None], hand_id: str) -> None:
        handler = zenoh.handlers.FifoChannel(OPERATOR_QUEUE)
        self._subs.append((fn, hand_id, self.session.declare_subscriber(key, handler)))

    def poll(self) -> None:
        """Handle every verdict, event and health message received so far."""
        for fn, hand_id, sub in self._subs:
            while (s := sub.try_recv()) is not None:
                with contextlib.suppress(ProtoError):
                    fn(hand_id, s.payload.to_bytes())

    def _verdict(self, hand_id: str, payload: bytes) -> None:
        self.verdicts[hand_id] = m.Verdict.decode(payload)

    def _event(self, hand_id: str, payload: bytes) -> None:
        e = m.Event.decode(payload)
        self.events[hand_id].append(e)
        self._on_event(hand_id, e)

    def _health(self, hand_id: str, payload: bytes) -> None:
        self.deadlines[hand_id].add(m.Health.decode(payload))

    def loops(self, hand_id: str) -> tuple[LoopOutcome, ...]:
        """How the hand's loops kept their deadlines (none without ``deadlines``)."""
        return self.deadlines[hand_id].outcomes()

    def wait_verdicts(self, hands: Iterable[str], timeout_s: float) -> None:
        """Until every hand of ``hands`` has its verdict, or ``timeout_s``."""
        want, end = set(hands), time.monotonic() + timeout_s
        while True:
            self.poll()
            if want <= set(self.verdicts) or time.monotonic() >= end:
                return
            time.sleep(0.02)

    def close(self) -> None:
        self.poll()
        self.session.close()


def record_paths(opts: RunOptions, hands: Sequence[str], tag: str) -> dict[str, str]:
    """Each hand's recording ("" without one): ``record_path`` (with several hands, its
    ``{hand}`` replaced by the id, or ``_ID`` added before the suffix), else
    ``recordings/TAG_ID.mcap``; a split recording's directory (``REC`` for ``REC.mcap``:
    recorder.splits) when splitting."""
    if not opts.record:
        return {h: "" for h in hands}
    out = _record_files(opts, hands, tag)
    if opts.split_size_mb or opts.split_duration_s:
        return {h: str(set_dir(p)) for h, p in out.items()}
    return out


def _check_splits_free(opts: RunOptions, paths: Mapping[str, str]) -> None:
    """ServiceError before anything starts when a split recording's directory holds
    recordings already (the recorder would refuse it)."""
    if opts.split_size_mb or opts.split_duration_s:
        for p in paths.values():
            try:
                check_free(Path(p))
            except RecordingError as e:
                raise ServiceError(str(e)) from None


def _record_files(opts: RunOptions, hands: Sequence[str], tag: str) -> dict[str, str]:
    if not opts.hands:
        return {hands[0]: opts.record_path or f"recordings/{tag}_{hands[0]}.mcap"}
    out = {}
    for h in hands:
        if "{hand}" in opts.record_path:
            out[h] = opts.record_path.replace("{hand}", h)
        elif opts.record_path:
            base = Path(opts.record_path)
            out[h] = str(base.with_name(f"{base.stem}_{h}{base.suffix or '.mcap'}"))
        else:
            out[h] = f"recordings/{tag}_{h}.mcap"
    return out


def _var(opts: RunOptions, name: str, hand_id: str) -> str:
    """The variable a hand's services read ``name`` from (topology.expand)."""
    return hand_var(name, hand_id) if opts.hands else name


def _profiles(opts: RunOptions) -> tuple[str, ...]:
    return ("view",) * opts.view + ("serial",) * opts.serial_boards


def stack_graph(opts: RunOptions, n_fingers: int) -> Graph:
    """The checked graph of one hand of the run's compose files (ConfigError: one line)."""
    return load_graph(list(opts.files) or None, _profiles(opts), n_fingers)


def stack_topology(
    opts: RunOptions, env: Mapping[str, str], n_fingers: int
) -> dict[str, ServiceSpec]:
    """The services ``run`` starts: those of its compose files, for ``n_fingers`` fingers
    and ``opts.hands``, with the profiles the options ask for, the recorders only if
    recording."""
    recorders = stack_graph(opts, n_fingers).recorders
    files = list(opts.files) or None
    topo = load_topology(env, files, profiles=_profiles(opts), fingers=n_fingers, hands=opts.hands)
    return {
        n: s
        for n, s in topo.items()
        if (opts.record or base_name(n) not in recorders) and base_name(n) not in opts.hosted
    }


def stack_env(opts: RunOptions, port: int) -> dict[str, str]:
    """The environment compose.yaml's variables are read from for ``opts`` (this process's
    own, plus the run's settings; the router on 127.0.0.1:``port``), the recording paths
    aside (:func:`record_paths`)."""
    env = {
        **os.environ,
        "QDD_HAND_ID": (opts.hands or (opts.hand_id,))[0],
        "QDD_SCENARIO": opts.scenario,
        "QDD_CLOCK": opts.clock,
        "QDD_SEED": str(opts.seed),
        "QDD_SET": ";".join(opts.sets),
        "QDD_PORT": str(port),
        "QDD_RECORD": "true" if opts.record else "false",
        "QDD_SPLIT_SIZE_MB": str(opts.split_size_mb),
        "QDD_SPLIT_DURATION_S": str(opts.split_duration_s),
        "QDD_EPISODES": "true" if opts.episodes else "false",
        "QDD_TIMEOUT_S": str(opts.timeout_s),
        "QDD_PROFILE": opts.profile,
        "QDD_CERTS": str(Path(opts.certs).resolve()),
        "QDD_AUTH": opts.auth,
        "QDD_VIEW_PORT": str(opts.view_port),
    }
    if opts.stamp_clock:
        env["QDD_STAMP_CLOCK"] = opts.stamp_clock
    if opts.rt_priority is not None:
        env["QDD_RT_PRIORITY"] = str(opts.rt_priority)
    if opts.hands:  # secure: identities per hand (NAME.ID), the router's ACL for each hand
        env["QDD_ACL_HANDS"] = ",".join(opts.hands)
    return env


def run(opts: RunOptions, out: Callable[[str], None] = print) -> RunResult:
    """Run one scenario on a fresh local stack; returns the outcome (never leaves processes)."""
    if opts.view:
        _check_view_port(opts.view_port)
    hands = opts.hands or (opts.hand_id,)
    port = opts.port or free_port()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    tag = f"{stamp}_{Path(opts.scenario).stem}"
    paths = record_paths(opts, hands, tag)
    _check_splits_free(opts, paths)
    log_dir = Path(opts.log_dir or f"logs/{tag}_{'_'.join(hands)}")
    log_dir.mkdir(parents=True, exist_ok=True)
    env = stack_env(opts, port)
    for h, path in paths.items():
        env[_var(opts, "QDD_RECORD_PATH", h)] = str(Path(path).resolve()) if path else ""
    op_cfg = resolve("operator", env={**env, "QDD_CONNECT": f"tcp/127.0.0.1:{port}"})
    n_fingers = hand_params(op_cfg).n_fingers
    rt_priority = op_cfg.rt_priority
    if rt_priority and (why := fifo_permitted(rt_priority)):  # one line, not one per loop
        out(
            f"warning: realtime scheduling not permitted ({why}): the loops run at normal "
            f"priority and may miss deadlines; grant CAP_SYS_NICE or an rtprio limit of "
            f"{rt_priority} (docs/how-to/run-realtime.md), or set --rt-priority 0"
        )
        rt_priority = 0
    env["QDD_RT_PRIORITY"] = str(rt_priority)
    if opts.serial_boards:  # each board's pseudo-terminal, linked in the log directory
        env["QDD_SERIAL_BOARDS"] = "true"
        for h in hands:
            for f in range(n_fingers):
                link = f"{h}-board{f}.pty" if opts.hands else f"board{f}.pty"
                env[_var(opts, f"QDD_SERIAL{f}", h)] = str((log_dir / link).resolve())
    for router in (True, False):  # the credentials are checked before anything starts
        zenoh_config(op_cfg, router)
    graph = stack_graph(opts, n_fingers)
    env["QDD_GRAPH"] = graph.to_json()  # every service runs in this graph
    for h in opts.hands:  # and each hand's own identities (one of them stands for all)
        zenoh_config(resolve(graph.barrier[0], env={**env, "QDD_HAND_ID": h}), False)
    topo = stack_topology(opts, env, n_fingers)
    for spec in topo.values():  # a user's node is checked before anything starts
        if spec.command[:2] == ("qddhand", "node") and (spec.hand or hands[0]) == hands[0]:
            check_node_command(list(spec.command[1:]), {**env, **spec.environment})
    # each hand's services (one hand: all but the router)
    groups = {
        h: [n for n, s in topo.items() if n not in SHARED and (s.hand or hands[0]) == h]
        for h in hands
    }
    stack = Stack(env, log_dir, last=graph.recorders)
    say = (lambda s: None) if opts.quiet else out
    who = (lambda h, src: f"{h} {src}") if opts.hands else (lambda h, src: src)
    interrupted: list[int] = []
    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {
            sig: signal.signal(sig, lambda n, f: interrupted.append(n))
            for sig in (signal.SIGINT, signal.SIGTERM)
        }
    operator = None
    failed: dict[str, str] = {}  # hand -> its first failed service
    stuck: set[str] = set()  # hands whose recorder outlived the others too long
    try:
        stack.start(topo["router"])
        _wait_port(stack, "router", port, 10.0)
        operator = Operator(
            op_cfg,
            hands,
            lambda h, e: say(f"  [{who(h, e.source)}] {e.kind}: {e.detail}"),
            deadlines=opts.clock == "realtime",
            loops=loops_of(graph),
        )
        viewer = [n for n in topo if base_name(n) == "viewer"]
        for name in viewer:  # subscribed once it serves, before any other service starts
            stack.start(topo[name])
            _wait_port(stack, name, opts.view_port, 30.0)
            say(f"viewer: open ws://127.0.0.1:{opts.view_port} in Foxglove")
        for name, spec in topo.items():  # what the others open at start comes first
            if spec.ready_file and name not in stack.procs:
                stack.start(spec)
                _wait_file(stack, name, Path(spec.ready_file), 30.0)
        for name, spec in topo.items():
            if name not in stack.procs:
                stack.start(spec)
        link = "tls" if opts.profile == "secure" else "tcp"
        say(f"stack up on {link}/127.0.0.1:{port} (hand {', '.join(hands)}), logs in {log_dir}/")
        finals = {h: [n for n in g if topo[n].attach] for h, g in groups.items()}
        running = set(hands)
        waiting = {
            h: RecorderWait([n for n in finals[h] if base_name(n) in graph.recorders])
            for h in hands
        }
        while running and not interrupted:
            if opts.stop is not None and opts.stop.is_set():
                interrupted.append(signal.SIGINT)
                break
            for h in sorted(running):
                codes = {n: stack.procs[n].poll() for n in finals[h]}
                late = waiting[h].late(codes, time.monotonic(), opts.recorder_timeout_s, say)
                if late:
                    if h in failed:  # realtime: a service failed before; that is the error
                        say(f"  {late} had not finished either: stopped")
                    else:
                        failed[h] = late
                        stuck.add(h)
                    running.discard(h)
                    stack.stop(names=groups[h])
                    continue
                bad = [n for n, c in codes.items() if c not in (None, 0)]
                if bad and h not in failed:
                    failed[h] = bad[0]
                    if opts.clock != "realtime" or base_name(bad[0]) == graph.clock:
                        running.discard(h)  # lockstep cannot go on without a participant
                        stack.stop(names=groups[h])  # the other hands go on
                        continue
                    # realtime: the safety chain takes over; the others run to the end
                    say(f"  service {bad[0]} exited with code {codes[bad[0]]}; the others go on")
                if all(c is not None for c in codes.values()):
                    running.discard(h)
            operator.poll()
            time.sleep(0.05)
        if not interrupted:  # the verdicts may still be in flight
            operator.wait_verdicts([h for h in hands if h not in failed], 2.0)
    finally:
        stack.stop()
        if operator is not None:
            operator.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    if interrupted:
        say(f"interrupted by {signal.Signals(interrupted[0]).name}: stack stopped")
    results = tuple(
        _judged(
            h,
            operator=operator,
            record_path=paths[h],
            failed=failed.get(h, ""),
            stuck_s=opts.recorder_timeout_s if h in stuck else None,
            interrupted=bool(interrupted),
            stack=stack,
            out=out,
            several=bool(opts.hands),
        )
        for h in hands
    )
    code = max(r.code for r in results)
    if not opts.hands:
        (r,) = results
        return RunResult(
            code, r.verdict, r.events, r.record_path, str(log_dir), r.failed, results, rt_priority
        )
    bad = "; ".join(f"{r.hand_id}: {r.failed}" for r in results if r.failed)
    return RunResult(code, None, [], "", str(log_dir), bad, results, rt_priority)


def _judged(
    hand_id: str,
    *,
    operator: Operator | None,
    record_path: str,
    failed: str,
    stuck_s: float | None,
    interrupted: bool,
    stack: Stack,
    out: Callable[[str], None],
    several: bool,
) -> HandResult:
    """One hand's outcome, its error (if any) printed with the end of the failed log, and
    (realtime) how its loops kept their deadlines."""
    verdict = operator.verdicts.get(hand_id) if operator else None
    events = operator.events[hand_id] if operator else []
    res = HandResult(hand_id, EXIT_ERROR, verdict, events, record_path)
    if operator is not None:
        res.loops = operator.loops(hand_id)
    if interrupted:
        res.failed = "interrupted"
    elif failed:
        res.failed = failed
        log = stack.log_dir / f"{failed}.log"
        if stuck_s is not None:
            out(
                f"error: {failed} had not finished {stuck_s:g} s after the other services "
                f"ended (--recorder-timeout-s): stopped, its recording may be cut; end of {log}:"
            )
        else:
            out(
                f"error: service {failed} exited with code {stack.procs[failed].returncode}; "
                f"end of {log}:"
            )
        out(stack.tail(failed))
    elif verdict is None:
        res.failed = "no verdict"
        out("error: the run ended without a verdict" + f" (hand {hand_id})" * several)
    elif record_path and (why := recording_gap(record_path)):
        res.failed = "recording"
        out(f"error: {why}" + f" (hand {hand_id})" * several)
    else:
        res.code = EXIT_PASS if verdict.passed else EXIT_FAIL
        res.lost = recording_losses(record_path)
    return res


class RecorderWait:
    """How long one hand's recorders have outlived its other attached services."""

    def __init__(self, recorders: list[str]) -> None:
        self.recorders = recorders
        self.since: float | None = None  # when the others had all ended (monotonic, s)
        self.told = False

    def late(
        self,
        codes: dict[str, int | None],
        now_s: float,
        timeout_s: float,
        say: Callable[[str], None],
    ) -> str:
        """The recorder still running ``timeout_s`` after the others ended ('' if none);
        says once, after RECORDER_NOTICE_S, that it is being waited for."""
        busy = [n for n in self.recorders if codes[n] is None]
        others_done = all(c is not None for n, c in codes.items() if n not in self.recorders)
        if not busy or not others_done:
            return ""
        if self.since is None:
            self.since = now_s
        waited = now_s - self.since
        if waited >= timeout_s:
            return busy[0]
        if waited >= RECORDER_NOTICE_S and not self.told:
            self.told = True
            say(f"  waiting for {busy[0]} to finish writing (up to {timeout_s:g} s)")
        return ""


def recording_losses(path: str) -> tuple[str, ...]:
    """The recorder's gap events in a judged run's recording (none without one), and its
    early stop (a full disk) last."""
    if not path:
        return ()
    try:
        rec = open_recordings(path)
    except RecordingError:
        return ()
    stop = stopped_text(rec)
    return (*lost(rec), stop) if stop else tuple(lost(rec))


def recording_gap(path: str) -> str:
    """What is wrong with the recording of a judged run ('' if it holds the verdict)."""
    try:
        rec = open_recordings(path)
    except RecordingError as e:
        return str(e)
    if stop := stopped_text(rec):  # realtime: judged on the hand, the stop a warning
        return f"{path}: {stop}" if rec.lockstep else ""
    if rec.outcome is None:
        return (
            f"{path} lacks the session's end and its verdict: the recorder did not receive "
            "them (a recorder that reads nothing for 5 s loses its links: docs/design.md §9; "
            "its log says what it saw)"
        )
    if rec.lockstep and (gaps := "; ".join(lost(rec)) or missing_text(rec)):
        return (
            f"{path} lacks messages its senders counted ({gaps}): the recorder lost them "
            "(a recorder that reads nothing for 5 s loses its links: docs/design.md §9)"
        )
    return ""
