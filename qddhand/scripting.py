"""Drive the stack from Python: :func:`run_scenario` runs one scenario to its verdict, and
:class:`Stack` keeps one running while a script steers it and reads its streams.

Both start the real multi-process stack of ``qddhand run`` (router, physics, a board per
finger, the coordinator, the recorder; the graph of compose.yaml and ``graph`` overlays),
and both leave no process behind: not on return, not on an exception, not on
KeyboardInterrupt, and, should the script itself be killed, the services stop by
themselves when their launcher is gone. ``qddhand run`` is :func:`run_scenario` with
printing around it. Bad input raises before anything starts: :class:`ScenarioError` (a
scenario or override), :class:`ConfigError` (an option), :class:`StackError` (the stack
failed)::

    import qddhand

    res = qddhand.run_scenario("press", overrides={"task.k_n_m": [150, 150]})
    print(res.passed, res.metrics["force_mean_n"], res.counts["finger/0/command"])

    with qddhand.Stack("hold_ball", duration_s=30) as stack:
        stack.set_gains(k_x=250)
        for truth in stack.stream("truth", limit=100):
            print(truth.t_ns, truth.fingertip_m)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import queue
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from qddhand import launcher
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.split_set import open_recordings
from qddhand.scenario_check import check_scenario
from qddhand.scenarios.errors import ScenarioError
from qddhand.scenarios.loader import load_scenario
from qddhand.services.errors import ConfigError, ServiceError
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell.bus import open_session
from qddhand.services.shell.deadlines import LoopOutcome
from qddhand.services.shell.params import hand_params

__all__ = ["ConfigError", "Result", "ScenarioError", "Stack", "StackError", "run_scenario"]

StackError = ServiceError  # the stack could not start, a service failed, no answer came


@dataclasses.dataclass(frozen=True)
class Result:
    """What a run gave: its verdict, where it was recorded and what was recorded.

    ``code`` is ``qddhand run``'s exit code (0 passed, 1 failed, 2 error); ``passed`` is
    None when no verdict came (``failed`` says why); ``counts``: messages recorded per
    stream, by key under ``hand/{id}/`` (empty without a recording); ``deadlines``: realtime
    only, each loop's deadline record. ``hands``: one per hand, as ``qddhand run
    --hands`` reports them (the fields above are the first hand's); ``rt_priority``: the
    SCHED_FIFO priority the loops ran at (0: normal scheduling, as in lockstep by default or
    where FIFO is not permitted)."""

    code: int
    passed: bool | None
    reason: str
    metrics: dict[str, float]
    recording: Path | None
    counts: dict[str, int]
    deadlines: tuple[LoopOutcome, ...]
    events: tuple[m.Event, ...]
    log_dir: Path
    failed: str = ""
    hands: tuple[launcher.HandResult, ...] = ()
    rt_priority: int = 0


def _sets(overrides: Mapping[str, Any]) -> tuple[str, ...]:
    """``--set`` strings of ``overrides``: a string as given, anything else as JSON (a list
    ``[150, 150]`` is the TOML-like ``[150, 150]`` the scenario loader reads)."""
    out = []
    for k, v in overrides.items():
        if not isinstance(k, str) or not k:
            raise ScenarioError(f"override {k!r}: a key is a dotted name such as task.k_n_m")
        out.append(f"{k}={v if isinstance(v, str) else json.dumps(v)}")
    return tuple(out)


def override_strings(overrides: Mapping[str, Any]) -> dict[str, str]:
    """``overrides`` as the scenario loader takes them (key -> ``--set`` value string)."""
    return dict(s.split("=", 1) for s in _sets(overrides))


def options(
    scenario: str,
    *,
    seed: int = 0,
    clock: str = "lockstep",
    overrides: Mapping[str, Any] | None = None,
    graph: Sequence[str | Path] = (),
    record: str | Path | bool | None = None,
    **more: Any,
) -> launcher.RunOptions:
    """The run's options, checked before anything starts: the scenario with ``overrides``
    builds for its hand (ScenarioError naming the key), the options are valid (ConfigError),
    every ``graph`` file exists. ``more``: any other field of :class:`launcher.RunOptions`
    (``hand_id``, ``hands``, ``profile``, ``certs``, ``view``, ``log_dir``, ...)."""
    if clock not in ("lockstep", "realtime"):
        raise ConfigError(f"clock {clock!r}: expected lockstep or realtime")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed {seed!r}: expected an integer >= 0")
    prio = more.get("rt_priority")
    if prio is not None and (
        not isinstance(prio, int) or isinstance(prio, bool) or not 0 <= prio <= 99
    ):
        raise ConfigError(f"rt_priority {prio!r}: expected None (auto) or an integer 0-99")
    sets = _sets(overrides or {})
    pairs = override_strings(overrides or {})
    check_scenario(
        scenario, pairs, hand_params(cfgmod.resolve("operator"), load_scenario(scenario, pairs))
    )
    files = tuple(str(f) for f in graph)
    for f in files:
        if not Path(f).is_file():
            raise ConfigError(f"graph file {f}: no such file")
    fields = {f.name for f in dataclasses.fields(launcher.RunOptions)} - {"sets", "files"}
    unknown = sorted(set(more) - fields)
    if unknown:
        raise ConfigError(f"unknown option {unknown[0]!r} (known: {', '.join(sorted(fields))})")
    opts = launcher.RunOptions(
        scenario=scenario,
        clock=clock,
        seed=seed,
        sets=sets,
        record=record not in (None, False),
        record_path="" if isinstance(record, bool) or record is None else str(record),
        files=files,
        **more,
    )
    return opts


def result_of(res: launcher.RunResult) -> Result:
    """The :class:`Result` of a launcher run (its first hand's fields on top)."""
    first = res.hands[0] if res.hands else None
    counts: dict[str, int] = {}
    rec = Path(first.record_path) if first and first.record_path else None
    if rec is not None and rec.exists():
        with contextlib.suppress(Exception):  # a damaged recording: the run says so already
            counts = {
                keys.split(k)[1]: n
                for k, n in open_recordings(rec).counts.items()
                if keys.split(k)[0] == first.hand_id
            }
    v = first.verdict if first else None
    return Result(
        code=res.code,
        passed=None if v is None else v.passed,
        reason="" if v is None else v.reason,
        metrics={} if v is None else dict(v.metrics),
        recording=rec,
        counts=counts,
        deadlines=first.loops if first else (),
        events=tuple(first.events if first else res.events),
        log_dir=Path(res.log_dir),
        failed=res.failed,
        hands=res.hands,
        rt_priority=res.rt_priority,
    )


def run_scenario(
    name: str,
    *,
    seed: int = 0,
    clock: str = "lockstep",
    overrides: Mapping[str, Any] | None = None,
    graph: Sequence[str | Path] = (),
    record: str | Path | bool | None = None,
    on_line: Callable[[str], None] | None = None,
    **more: Any,
) -> Result:
    """Run scenario ``name`` (a name of ``qddhand scenarios`` or a TOML path) on a fresh
    local stack to its verdict.

    ``overrides``: scenario keys (``{"task.k_n_m": [150, 150], "duration_s": 2}``);
    ``graph``: the compose files, merged in order as ``-f`` merges them (``["compose.yaml",
    "my.yaml"]``; empty: compose.yaml); ``record``: a path for the MCAP recording, True for
    one in recordings/, None for none; ``on_line``: called with each line ``qddhand
    run`` would print while it runs (events; default: silent). ``more``: any other field of
    ``qddhand.launcher.RunOptions``. Raises ScenarioError or ConfigError before anything
    starts; a stack that fails gives a Result with ``code`` 2 and ``failed``."""
    opts = options(
        name, seed=seed, clock=clock, overrides=overrides, graph=graph, record=record, **more
    )
    return run(opts, on_line=on_line)


def run(opts: launcher.RunOptions, on_line: Callable[[str], None] | None = None) -> Result:
    """Run checked :func:`options` to the verdict (what ``qddhand run`` calls)."""
    opts.quiet = on_line is None
    return result_of(launcher.run(opts, out=on_line or (lambda s: None)))


class Stack:
    """A running stack for a script: started on entry, torn down on exit, whatever happens.

    ``Stack(scenario, clock="realtime", duration_s=60, ...)`` takes :func:`run_scenario`'s
    arguments (``duration_s`` is the scenario's, as an override). Inside the ``with`` block:
    :meth:`set_gains`, :meth:`set_task` and :meth:`stop` steer the coordinator (the same
    validated path as ``qddhand control``), and :meth:`stream` yields a live stream's
    decoded messages. After the block, :attr:`result` is the run's :class:`Result`."""

    def __init__(
        self,
        scenario: str = "hold_ball",
        *,
        clock: str = "realtime",
        duration_s: float | None = None,
        overrides: Mapping[str, Any] | None = None,
        startup_timeout_s: float = 60.0,
        **kwargs: Any,
    ) -> None:
        over = dict(overrides or {})
        if duration_s is not None:
            over["duration_s"] = duration_s
        kwargs.setdefault("port", launcher.free_port())
        self.opts = options(scenario, clock=clock, overrides=over, **kwargs)
        self.opts.quiet = True
        self.opts.stop = threading.Event()
        self.hand_id = self.opts.hand_id
        self.startup_timeout_s = startup_timeout_s
        self.result: Result | None = None
        self._run: launcher.RunResult | None = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._session: Any = None
        self._cfg = cfgmod.resolve(
            "operator",
            env={
                "QDD_HAND_ID": self.hand_id,
                "QDD_CONNECT": f"tcp/127.0.0.1:{self.opts.port}",
                "QDD_PROFILE": self.opts.profile,
                "QDD_CERTS": self.opts.certs,
                "QDD_AUTH": self.opts.auth,
            },
        )

    # -- lifecycle --------------------------------------------------------------------------
    def __enter__(self) -> Stack:
        self._thread = threading.Thread(target=self._launch, name="qddhand-stack", daemon=True)
        self._thread.start()
        try:
            self._wait_running()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _launch(self) -> None:
        try:
            self._run = launcher.run(self.opts, out=lambda s: None)
        except BaseException as e:  # reported to the script by __enter__ / __exit__
            self._error = e

    def _wait_running(self) -> None:
        """Until physics steps the world (its first rotor state), the stack ends, or the
        startup timeout (StackError naming the log directory)."""
        deadline = time.monotonic() + self.startup_timeout_s
        while self._session is None:
            if not self.alive:
                self._raise_ended("before it ran")
            with contextlib.suppress(Exception):  # the router is not up yet
                self._session = open_session(self._cfg)
            if time.monotonic() > deadline:
                raise StackError(f"the stack did not start within {self.startup_timeout_s:g} s")
            time.sleep(0.05)
        with self._queue(keys.rotor(self.hand_id), 1) as first:
            while True:
                with contextlib.suppress(queue.Empty):
                    first.get(timeout=0.1)
                    return
                if not self.alive:
                    self._raise_ended("before physics ran")
                if time.monotonic() > deadline:
                    raise StackError(
                        f"physics did not run within {self.startup_timeout_s:g} s"
                        f" (logs: {self.log_dir})"
                    )

    def _raise_ended(self, when: str) -> None:
        if self._error is not None:
            raise self._error
        failed = self._run.failed if self._run else ""
        raise StackError(
            f"the stack ended {when}"
            + (f": {failed} failed" if failed else "")
            + f" (logs: {self.log_dir})"
        )

    @property
    def alive(self) -> bool:
        """Whether the stack still runs."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def log_dir(self) -> str:
        return self._run.log_dir if self._run else (self.opts.log_dir or "logs/")

    def __exit__(self, *exc: object) -> None:
        self.opts.stop.set()  # the launcher stops every process, recorder and router last
        if self._thread is not None:
            self._thread.join(timeout=60)
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None
        if self._run is not None:
            self.result = result_of(self._run)
        if self._error is not None and exc[0] is None:
            raise self._error

    def wait(self, timeout_s: float | None = None) -> Result | None:
        """Until the run ends by itself (its duration), or ``timeout_s``; its Result then."""
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
        if self._run is not None and not self.alive:
            self.result = result_of(self._run)
        return self.result

    # -- steering -----------------------------------------------------------------------------
    def _control(
        self, op: str, task: str = "", finger: int = -1, **params: float
    ) -> m.ControlReply:
        if self._session is None:
            raise StackError("the stack is not running (use it inside `with`)")
        try:
            req = m.ControlRequest(
                tick=0, t_ns=0, op=op, task=task, finger=finger,
                params={k: float(v) for k, v in params.items()},
            )  # fmt: skip
            payload = req.encode()
        except (ProtoError, TypeError, ValueError) as e:
            raise ConfigError(f"{op}: {e}") from None
        for r in self._session.get(keys.control(self.hand_id), payload=payload, timeout=5.0):
            if r.ok is not None:
                try:
                    return m.ControlReply.decode(r.ok.payload.to_bytes())
                except ProtoError as e:
                    raise StackError(f"malformed reply from the coordinator: {e}") from None
        raise StackError(f"no coordinator of hand {self.hand_id} answered {op} within 5 s")

    def set_gains(self, **gains: float) -> m.ControlReply:
        """New impedance gains (``k_x``, ``k_y``, ``b_x``, ``b_y``, ...); the reply says
        whether the coordinator took them and why not."""
        return self._control("set_gains", **gains)

    def set_task(self, task: str = "", finger: int = -1, **params: float) -> m.ControlReply:
        """Start ``task`` (empty: the scenario's own again) on ``finger`` (-1: every one)."""
        return self._control("set_task", task, finger, **params)

    def stop(self) -> m.ControlReply:
        """Stop the task: the coordinator commands zero torque."""
        return self._control("stop")

    # -- streams ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _queue(self, key: str, size: int) -> Iterator[_Ring]:
        """``key``'s newest ``size`` payloads while the block runs (a slow reader loses the
        oldest); its subscriber undeclared after: a finished stream costs nothing. A ring
        channel, not a Python callback: zenoh runs none of this process's Python on its own
        threads, which at interpreter exit could abort the process."""
        sub = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(size))
        try:
            yield _Ring(sub)
        finally:
            with contextlib.suppress(Exception):  # the session may be closed already
                sub.undeclare()

    def stream(
        self, key: str, *, limit: int | None = None, timeout_s: float = 5.0, buffer: int = 4096
    ) -> Iterator[Any]:
        """The decoded messages of stream ``key`` (under ``hand/{id}/``: ``truth``,
        ``finger/0/encoder``, a user stream's key), from now on; ``limit``: stop after that
        many. StackError when none comes for ``timeout_s`` or the stack ends; a message that
        does not decode is skipped (the recorder counts it). The subscription starts at the
        first ``next()`` and ends with the iteration (or the generator's close)."""
        if self._session is None:
            raise StackError("the stack is not running (use it inside `with`)")
        full = f"{keys.hand(self.hand_id)}/{key}"
        try:
            msg_type = keys.message_type(full)
        except (KeyError, ValueError, ProtoError):
            msg_type = None  # a user stream: its payload as a dict
        with self._queue(full, buffer) as q:
            n = 0
            while limit is None or n < limit:
                try:
                    raw = q.get(timeout=timeout_s)
                except queue.Empty:
                    state = "has ended" if not self.alive else f"sent nothing for {timeout_s:g} s"
                    raise StackError(f"stream {key}: the stack {state}") from None
                try:
                    msg = msg_type.decode(raw) if msg_type else _plain(raw)
                except ProtoError:
                    continue
                yield msg
                n += 1


class _Ring:
    """``get(timeout)`` of a subscriber's ring channel, as :class:`queue.Queue` has it."""

    def __init__(self, sub: Any) -> None:
        self.sub = sub

    def get(self, timeout: float) -> bytes:
        deadline = time.monotonic() + timeout
        while (s := self.sub.try_recv()) is None:
            if time.monotonic() > deadline:
                raise queue.Empty
            time.sleep(0.001)
        return s.payload.to_bytes()


def _plain(raw: bytes) -> dict:
    import msgpack

    return msgpack.unpackb(raw)
