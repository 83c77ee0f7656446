"""``HandEnv``: a Gymnasium environment on the real multi-process stack (docs/how-to/
train-a-policy.md).

The env starts one stack (router, physics, a board per finger, the recorder when it
records) whose services serve episodes (:mod:`qddhand.services.shell.episodes`), and hosts
the policy node of the graph in this process (:mod:`qddhand.gym.policy`) in place of the
coordinator. ``reset`` starts a fresh lockstep session in those same processes, from its
seed alone: the same seed and actions give the same observations. ``step`` hands the action
to the node, which publishes its torques to the boards; the next control tick's encoder
readings come back as the observation. Every process is stopped by :meth:`close`, on
leaving ``with``, at interpreter exit, and by itself when this process is killed.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import zenoh

from qddhand import launcher, scripting
from qddhand.gym.policy import ABORT, Handoff, PolicyNode, PolicySpec, StepOut, spaces_of
from qddhand.gym.rewards import make_shaping, verdict_reward
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.scenarios.loader import load_scenario
from qddhand.services.errors import ConfigError, ServiceError, Stopping
from qddhand.services.shell import config as cfgmod
from qddhand.services.shell.bus import Bus, open_session
from qddhand.services.shell.episodes import episode_config
from qddhand.services.shell.log import service_log
from qddhand.services.shell.node_runner import node_body
from qddhand.services.shell.params import hand_params, node_graph
from qddhand.services.shell.topology import default_compose_path

StackError = ServiceError
#: The graph overlay of the env: the policy node in place of the coordinator.
OVERLAY = Path(__file__).with_name("compose.yaml")
POLICY = "policy"
#: How long the services may wait for the next action (a policy that thinks, a paused
#: notebook), s; a vanished process is noticed by its liveliness at once, not by this.
THINK_S = 3600.0
#: How long the last step waits for physics' verdict, s.
VERDICT_S = 5.0


def _seed(seed: Any) -> int:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed {seed!r}: expected an integer >= 0 or None")
    return int(seed)


class HandEnv(gym.Env):
    """The hand on its stack as a Gymnasium env (see the module docstring).

    ``scenario``: a name of ``qddhand scenarios`` or a TOML path (reward and termination
    from its ``[success]``: :mod:`qddhand.gym.rewards`); ``action``: ``cartesian``,
    ``joint`` or ``torque`` (:mod:`qddhand.gym.spaces`); ``control_hz``: the control rate
    (the scenario's ``impedance_every`` ticks of 1 ms, 200 Hz by default); ``privileged``:
    the ground truth in the observation too; ``record``: False (training), True (each
    episode to ``recordings/``), or a directory for them, and ``reset(options={"record":
    PATH or False})`` decides for one episode; ``overrides``/``graph``: as
    :func:`qddhand.run_scenario` takes them; ``step_timeout_s``: the longest a step waits for
    the stack before StackError; ``hand_id``: the stack's (episode N runs as ``ID-eN``)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        scenario: str = "press",
        *,
        action: str = "cartesian",
        control_hz: float = 200.0,
        privileged: bool = False,
        record: bool | str | Path = False,
        overrides: Mapping[str, Any] | None = None,
        graph: Sequence[str | Path] = (),
        step_timeout_s: float = 30.0,
        startup_timeout_s: float = 60.0,
        log_dir: str | Path | None = None,
        hand_id: str = "gym",
    ) -> None:
        over = dict(overrides or {})
        base = load_scenario(scenario, scripting.override_strings(over))
        every = 1.0 / (control_hz * base.dt_s) if control_hz > 0 else 0.0
        if every < 1 or abs(every - round(every)) > 1e-9:
            raise ConfigError(
                f"control_hz {control_hz:g}: must divide the {1 / base.dt_s:g} Hz physics"
                f" tick (200, 250, 500, 1000 ...)"
            )
        over["clock.impedance_every"] = round(every)
        self._record_dir = (
            Path(record)
            if isinstance(record, (str, Path))
            else Path("recordings")
            if record
            else None
        )
        self.port = launcher.free_port()
        self.hand_id = hand_id
        files = [default_compose_path(), OVERLAY, *graph]
        self.opts = scripting.options(
            scenario,
            overrides=over,
            graph=files,
            hand_id=self.hand_id,
            port=self.port,
            episodes=True,
            hosted=(POLICY,),
            timeout_s=THINK_S,
            log_dir=str(log_dir or ""),
        )
        self.opts.record = self._record_dir is not None
        self.opts.quiet = True
        self.opts.stop = threading.Event()
        self.step_timeout_s, self.startup_timeout_s = step_timeout_s, startup_timeout_s
        self.spec_policy = PolicySpec(action, privileged)
        self._cfg = self._policy_config()
        self.scenario = load_scenario(self._cfg.scenario, self._cfg.overrides())
        params = hand_params(self._cfg, self.scenario)
        graph_nodes = node_graph(self._cfg, params.n_fingers)
        self._actions, self._observer = spaces_of(self.scenario, params, self.spec_policy)
        self.action_space = self._actions.space
        self.observation_space = self._observer.space
        self.max_steps = self.scenario.n_ticks // self.scenario.impedance_every - 1
        self._shaping = make_shaping(self.scenario.success)
        self._services = [
            n
            for n in graph_nodes.nodes
            if n != POLICY and (self.opts.record or n not in graph_nodes.recorders)
        ]
        self._episode = -1
        self._running = False
        self._handoff: Handoff | None = None
        self._driver: threading.Thread | None = None
        self._bus: Bus | None = None
        self._failure: BaseException | None = None
        self._verdicts: dict[str, m.Verdict] = {}
        self._launch_error: BaseException | None = None
        self._run: launcher.RunResult | None = None
        self._session: Any = None
        self._launch()
        self._finalizer = weakref.finalize(self, _shutdown, self.opts.stop, self._thread)

    # -- the stack --------------------------------------------------------------------------
    def _policy_config(self) -> cfgmod.ServiceConfig:
        env = launcher.stack_env(self.opts, self.port)
        env["QDD_CONNECT"] = f"tcp/127.0.0.1:{self.port}"
        env["QDD_TIMEOUT_S"] = str(THINK_S)
        env["QDD_LOG_LEVEL"] = "warning"
        cfg = cfgmod.resolve(POLICY, env=env)
        n = hand_params(cfg).n_fingers
        env["QDD_GRAPH"] = launcher.stack_graph(self.opts, n).to_json()
        return cfgmod.resolve(POLICY, env=env)

    def _launch(self) -> None:
        def run() -> None:
            try:
                self._run = launcher.run(self.opts, out=lambda s: None)
            except BaseException as e:  # reported by the next call
                self._launch_error = e

        self._thread = threading.Thread(target=run, name="qddhand-gym-stack", daemon=True)
        self._thread.start()
        try:
            self._wait_ready()
        except BaseException:
            self.close()
            raise

    def _stack_failed(self, when: str) -> StackError:
        if isinstance(self._launch_error, ServiceError):
            return self._launch_error
        log = self.opts.log_dir or "logs/"
        failed = self._run.failed if self._run is not None else ""
        why = f": {failed} failed" if failed else ""
        return StackError(f"the env's stack ended {when}{why} (logs: {log})")

    def _wait_ready(self) -> None:
        """Until every service serves episodes (its token under the env's hand id)."""
        deadline = time.monotonic() + self.startup_timeout_s
        op = cfgmod.resolve("operator", env={"QDD_CONNECT": self._cfg.connect[0]})
        while self._session is None:
            with contextlib.suppress(ServiceError):  # the router is not up yet
                self._session = open_session(op)
            if not self._thread.is_alive():
                raise self._stack_failed("before it ran")
            if time.monotonic() > deadline:
                raise StackError(f"the env's stack did not start in {self.startup_timeout_s:g} s")
            time.sleep(0.02)
        self._verdict_sub = self._session.declare_subscriber(
            f"{keys.ROOT}/*/verdict", zenoh.handlers.FifoChannel(64)
        )
        self._request_pub = self._session.declare_publisher(keys.episode(self.hand_id))
        prefix = f"{keys.ROOT}/{self.hand_id}/alive/"
        while True:
            up = {
                str(r.ok.key_expr).removeprefix(prefix)
                for r in self._session.liveliness().get(keys.alive_all(self.hand_id), timeout=1.0)
                if r.ok is not None
            }
            if set(self._services) <= up:
                return
            if not self._thread.is_alive():
                raise self._stack_failed("before it ran")
            if time.monotonic() > deadline:
                missing = ", ".join(sorted(set(self._services) - up))
                raise StackError(
                    f"the env's services not up in {self.startup_timeout_s:g} s: {missing}"
                )
            time.sleep(0.02)

    def _take_verdicts(self) -> None:
        while (sample := self._verdict_sub.try_recv()) is not None:
            with contextlib.suppress(ProtoError):
                v = m.Verdict.decode(sample.payload.to_bytes())
                self._verdicts[keys.split(str(sample.key_expr))[0]] = v

    def _request(self, req: m.EpisodeRequest) -> None:
        self._request_pub.put(req.encode())

    # -- episodes ---------------------------------------------------------------------------
    def _record_path(self, n: int, options: Mapping[str, Any]) -> str:
        unknown = sorted(set(options) - {"record"})
        if unknown:
            raise ValueError(f"reset option {unknown[0]!r}: the one known option is 'record'")
        chosen = options.get("record", None)
        if chosen is None:
            chosen = (
                self._record_dir / f"{self.scenario.name}_e{n:04d}.mcap"
                if self._record_dir
                else False
            )
        if chosen is False:
            return ""
        if self._record_dir is None:
            raise ValueError(
                "reset(options={'record': ...}): make the env with record=True to record"
            )
        path = Path(chosen).resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return str(path)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        self._end_episode()
        self._check_stack()
        n = self._episode + 1
        record_path = self._record_path(n, options or {})
        ep_seed = _seed(seed) if seed is not None else int(self.np_random.integers(2**31))
        self._episode = n
        req = m.EpisodeRequest(
            tick=0, t_ns=0, episode=n, seed=ep_seed, record_path=record_path, abort=False
        )
        self._handoff = Handoff(self.spec_policy)
        self._failure = None
        self._shaping.reset()
        cfg = episode_config(self._cfg, req)
        self._ep_hand = cfg.hand_id
        self._driver = threading.Thread(
            target=self._drive, args=(cfg,), name="qddhand-gym-policy", daemon=True
        )
        self._request(req)
        self._driver.start()
        self._running = True
        out = self._next(self.startup_timeout_s)
        self._steps = 0
        info = self._info(out, episode=n, seed=ep_seed, hand_id=self._ep_hand, record=record_path)
        return out.obs, info

    def _drive(self, cfg: cfgmod.ServiceConfig) -> None:
        """The driver thread: the policy node's session of one episode."""
        node = type("HostedPolicy", (PolicyNode,), {"handoff": self._handoff})
        try:
            with Bus(cfg, service_log(POLICY, "warning"), signals=False) as bus:
                self._bus = bus
                node_body(node, {})(cfg, bus, bus.log)
        except Stopping:
            pass
        except BaseException as e:  # the step that waits reports it
            self._failure = e
        finally:
            self._bus = None
            assert self._handoff is not None
            self._handoff.out.put(None)

    def _info(self, out: StepOut, **more: Any) -> dict[str, Any]:
        return {"tick": out.k, "phase": out.phase, **more}

    def _next(self, timeout_s: float) -> StepOut:
        """The node's next step out; StackError when the episode's session failed."""
        assert self._handoff is not None
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                out = self._handoff.out.get(timeout=0.05)
            except queue.Empty:
                if not self._thread.is_alive():
                    self._running = False
                    raise self._stack_failed(f"during episode {self._episode}") from None
                if time.monotonic() > deadline:
                    raise StackError(
                        f"episode {self._episode}: no observation within {timeout_s:g} s"
                        f" (logs: {self.opts.log_dir or 'logs/'})"
                    ) from None
                continue
            if out is None:
                self._running = False
                why = self._failure or "its session ended"
                raise StackError(
                    f"episode {self._episode} failed: {why} (logs: {self.opts.log_dir or 'logs/'})"
                )
            return out

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise gym.error.ResetNeeded("call reset() before step() (and after an episode ends)")
        a = self._actions.check(action)  # ValueError: nothing is sent
        assert self._handoff is not None
        self._handoff.actions.put(a)
        out = self._next(self.step_timeout_s)
        self._steps += 1
        reward, terminated = self._shaping.step(out.truth)
        info = self._info(out)
        if out.last:
            verdict = self._wait_verdict()
            reward += verdict_reward(verdict)
            info["verdict"] = verdict
            self._end_episode()
        elif terminated:
            self._end_episode()
        return out.obs, float(reward), terminated, out.last and not terminated, info

    def _wait_verdict(self) -> m.Verdict | None:
        deadline = time.monotonic() + VERDICT_S
        while self._ep_hand not in self._verdicts and time.monotonic() < deadline:
            self._take_verdicts()
            time.sleep(0.001)
        return self._verdicts.pop(self._ep_hand, None)

    def _end_episode(self) -> None:
        """The running episode's session over: aborted unless it has ended by itself."""
        driver = self._driver
        if driver is None:
            return
        if driver.is_alive():
            self._request(
                m.EpisodeRequest(
                    tick=0, t_ns=0, episode=self._episode, seed=0, record_path="", abort=True
                )
            )
            assert self._handoff is not None
            self._handoff.actions.put(ABORT)
            bus = self._bus
            if bus is not None:
                bus.request_stop("episode aborted")
        driver.join(timeout=10.0)
        self._driver = None
        self._running = False

    def _check_stack(self) -> None:
        if not self._thread.is_alive():
            raise self._stack_failed("")

    def close(self) -> None:
        """Stop every process of the stack (idempotent)."""
        with contextlib.suppress(Exception):
            self._end_episode()
        _shutdown(self.opts.stop, getattr(self, "_thread", None))
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None
        super().close()


def _shutdown(stop: threading.Event, thread: threading.Thread | None) -> None:
    """Stop the stack's launcher, which stops every process (the recorder last)."""
    stop.set()
    if thread is not None and thread.is_alive() and thread is not threading.current_thread():
        thread.join(timeout=60)
