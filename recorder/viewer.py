"""viewer service: one hand's streams, served live to Foxglove (docs/design.md §1).

A read-only bridge. One ring subscription on ``hand/{id}/**`` read in the loop thread (a
ring, not a FIFO: a viewer that falls behind loses its oldest samples and never holds up the
network thread, so it cannot slow the stack). Each message is decoded by its declaration
(malformed ones and keys outside the contract are counted and dropped; a user stream's,
services.shell.schemas, by the type of the schema its publisher serves: asked once per key
without waiting, its samples dropped until it arrives, the key dropped if none does within
``SCHEMA_TIMEOUT_S``, its samples throttled like the periodic streams) and logged through
:class:`qddhand.recorder.foxglove_log.FoxgloveLog`, the translation of
``qddhand export --foxglove``,
onto a Foxglove WebSocket server (``ws://view_host:view_port``): the same JSON channels and
3D scene. The periodic streams are forwarded at most ``view_max_hz`` times per wall second
each; a sample skipped so, or one no client is subscribed to, is not decoded.

Log time is the receive wall-clock time, epoch ns, whatever the clock: Foxglove's live
timeline follows it, it advances as fast as the stack runs (a lockstep run faster than real
time, a replay at its rate), and it bounds the viewer's work per wall second. Each
message's own ``tick`` and ``t_ns`` are in its JSON.

Publishes nothing, not even health or a liveliness token: the secure profile's ``viewer``
identity may only read. Waits ``startup_timeout_s`` for the hand's first message, then
serves until SIGTERM/SIGINT (or its launcher's exit), through quiet spells and new sessions.
"""

from __future__ import annotations

import contextlib
import time

import foxglove
import zenoh

from qddhand.hand_model.params import HandParams
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.recorder.foxglove_log import FoxgloveLog
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ConfigError, WaitTimeout
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.health import process_cpu_s
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.params import hand_params
from qddhand.services.shell.schemas import SchemaClient, is_user_type

QUEUE = 16384  # samples (3 s of a realtime stack); when full the oldest are dropped
BATCH = 4096  # samples handled between two checks of the loop conditions
IDLE_S = 0.01  # wall s asleep when the queue is empty
HINT_QUERY_S = 1.0  # wall s spent asking the router which hands are alive, for an error
#: The streams of one message per tick (or impedance tick): the ones ``view_max_hz`` limits.
#: Events, health and the verdict always go through.
THROTTLED = (m.RotorState, m.EncoderReading, m.TorqueCommand, m.GroundTruth, m.CoordinatorState)
#: The type of a user stream whose schema is awaited (its samples are skipped meanwhile).
_ASKED = type("SchemaAsked", (), {})


class Throttle:
    """At most ``max_hz`` samples per stream and wall second (0: no limit); time is an input."""

    def __init__(self, max_hz: float) -> None:
        self.period_ns = round(1e9 / max_hz) if max_hz > 0 else 0
        self.next_ns: dict[str, int] = {}

    def admit(self, stream: str, now_ns: int) -> bool:
        if now_ns < self.next_ns.get(stream, 0):
            return False
        self.next_ns[stream] = now_ns + self.period_ns
        return True


def serve(context: foxglove.Context, host: str, port: int, name: str) -> foxglove.WebSocketServer:
    """The Foxglove WebSocket server of ``context``; ConfigError when it cannot listen."""
    try:
        return foxglove.start_server(name=name, host=host, port=port, context=context)
    except RuntimeError as e:  # the SDK's FoxgloveError, e.g. "Failed to bind port: ..."
        why = str(e).removeprefix("FoxgloveError: ")
        hint = " (another viewer? choose another port)" if "in use" in why else ""
        raise ConfigError(f"cannot serve Foxglove on {host}:{port}: {why}{hint}") from None


def scene_inputs(cfg: ServiceConfig) -> tuple[HandParams, Scenario]:
    """The hand and the scenario the 3D scene is drawn from (errors before any connection)."""
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    return hand_params(cfg, scenario), scenario


def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
    bridge(cfg, bus, log, *scene_inputs(cfg))


def bridge(
    cfg: ServiceConfig, bus: Bus, log: ServiceLog, params: HandParams, scenario: Scenario
) -> None:
    """Subscribe, serve, forward until a stop request."""
    sub = bus.session.declare_subscriber(
        keys.everything(cfg.hand_id), zenoh.handlers.RingChannel(QUEUE)
    )
    context = foxglove.Context()
    try:
        server = serve(context, cfg.view_host, cfg.view_port, f"qddhand {cfg.hand_id}")
        try:
            flog = FoxgloveLog(context, params, scenario, cfg.hand_id)
            url = f"ws://{cfg.view_host}:{server.port}"
            log.info(f"serving hand {cfg.hand_id} at {url}: open it in Foxglove", url=url)
            _forward(cfg, bus, log, sub, flog)
        finally:
            server.stop()
    finally:
        sub.undeclare()


def _forward(
    cfg: ServiceConfig, bus: Bus, log: ServiceLog, sub: zenoh.Subscriber, flog: FoxgloveLog
) -> None:
    """The receive loop, until a stop request; logs what it bridged and its CPU (% of a core,
    from the first message on)."""
    throttle = Throttle(cfg.view_max_hz)
    types: dict[str, type | None] = {}  # recorded key -> its message type (None: no such key)
    schemas = SchemaClient(bus.session)
    counts = {"received": 0, "forwarded": 0, "skipped": 0}
    try_recv = sub.try_recv
    deadline = time.monotonic() + cfg.startup_timeout_s
    first_s = first_cpu_s = 0.0

    def handle(s: zenoh.Sample) -> None:
        key = keys.recorded(str(s.key_expr))
        now_ns = time.time_ns()
        if key not in types:
            try:
                types[key] = keys.message_type(key)
            except ProtoError as e:
                try:
                    keys.check_user_suffix(keys.split(key)[1])
                except ProtoError:
                    types[key] = None
                    bus.reject(key, e)
                else:  # a user stream: its type is the schema its publisher serves
                    types[key] = _ASKED
                    schemas.ask(key)
        kind = types[key]
        if kind is None:
            return
        if kind is _ASKED:
            counts["skipped"] += 1  # its schema is awaited
            return
        throttled = kind in THROTTLED or is_user_type(kind)
        if (throttled and not throttle.admit(key, now_ns)) or not flog.wanted(key):
            counts["skipped"] += 1  # over the rate, or no client subscribed to it
            return
        try:
            msg = kind.decode(s.payload.to_bytes())
        except ProtoError as e:
            bus.reject(key, e)
            return
        flog.log(key, msg, now_ns)
        counts["forwarded"] += 1

    while not bus.stop.is_set():
        n = 0
        while n < BATCH and (s := try_recv()) is not None:
            if not counts["received"]:
                log.info("receiving", hand=cfg.hand_id, first=str(s.key_expr))
                first_s, first_cpu_s = time.monotonic(), process_cpu_s()
            counts["received"] += 1
            handle(s)
            n += 1
        for a in schemas.poll():
            types[a.key] = a.msg_type
            if a.msg_type is None:
                bus.reject(a.key, ProtoError(f"user stream refused: {a.why}"))
            else:
                log.info("user stream", key=a.key, type=a.msg_type.NAME, version=a.msg_type.VERSION)
        if not counts["received"] and time.monotonic() > deadline:
            raise WaitTimeout(_nothing_received(cfg, bus.session))
        if n == 0:
            time.sleep(IDLE_S)
    log.info("stopping", reason=bus.stop_reason or "stop requested")
    busy_s = time.monotonic() - first_s
    cpu_pct = (process_cpu_s() - first_cpu_s) / busy_s * 100 if counts["received"] else 0.0
    log.info("bridged", rejected=bus.rejected, **counts, cpu_pct=f"{cpu_pct:.1f}")


def _nothing_received(cfg: ServiceConfig, session: zenoh.Session) -> str:
    """Why the hand may be silent, from the liveliness tokens the router knows."""
    hands: set[str] = set()
    for reply in session.liveliness().get(f"{keys.ROOT}/*/alive/*", timeout=HINT_QUERY_S):
        if reply.ok is not None:
            with contextlib.suppress(ProtoError):
                hands.add(keys.split(str(reply.ok.key_expr))[0])
    seen = (
        f"hands with services alive there: {', '.join(sorted(hands))} (is the hand id right?)"
        if hands
        else "no service of any hand is alive there (is a stack or a replay running?)"
    )
    return (
        f"no messages from hand {cfg.hand_id} on {','.join(cfg.connect)} within "
        f"{cfg.startup_timeout_s:g} s; {seen}"
    )
