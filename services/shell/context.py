"""What a node sees of the stack while it is built: :class:`NodeContext` (design §3.4).

A node's constructor takes one context. Through it the node declares its inputs
(:meth:`NodeContext.input`) and its outputs (:meth:`NodeContext.publisher`) by key under
``hand/{id}/`` and message type; reads its hand (``params``), its scenario, its own
parameters (:meth:`NodeContext.param`: the graph block's ``params``, then ``--param``) and
logs; and raises events (``events``). The context checks every declaration against the
graph the node runs in: a key it does not declare, a type that is not a declared message,
an output of another type than the graph's. A user message type's JSON Schema is served to
the recorder (services.shell.schemas) from the moment its publisher is declared.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from qddhand.hand_model.params import HandParams
from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.proto.errors import ProtoError
from qddhand.scenarios.loader import Scenario
from qddhand.services.errors import ConfigError
from qddhand.services.shell.bus import Bus, Publisher, Queryable
from qddhand.services.shell.graph import BUILTIN_TYPES, Graph, GraphNode
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import EventPort, Input
from qddhand.services.shell.params import node_graph
from qddhand.services.shell.schemas import parse_reply, schema_reply, serve_schema

_FINGER_WILDCARD = re.compile(r"(^|/)\*(/|$)")


def is_message_type(cls: Any) -> bool:
    """Whether ``cls`` is a message declared with ``@message`` (proto.message)."""
    return (
        isinstance(cls, type)
        and all(hasattr(cls, a) for a in ("NAME", "VERSION", "decode", "json_schema"))
        and cls.VERSION is not None
    )


class NodeContext:
    """The stack as one node sees it while it is built (see the module docstring)."""

    def __init__(
        self,
        bus: Bus,
        log: ServiceLog,
        graph: Graph,
        scenario: Scenario,
        params: HandParams,
        *,
        node_params: Mapping[str, str] | None = None,
    ) -> None:
        self.bus, self.log, self.graph = bus, log, graph
        self.name: str = bus.name
        self.hand_id: str = bus.cfg.hand_id
        self.clock: str = bus.cfg.clock
        self.scenario, self.params = scenario, params
        self.fingers: tuple[int, ...] = tuple(range(params.n_fingers))
        self.finger: int | None = bus.cfg.finger  # a per-finger node's own (foc --finger N)
        self.dt_s: float = scenario.dt_s
        self.events = EventPort(bus, log, self.name)
        self.declared: GraphNode | None = graph.nodes.get(self.name)
        self._given = dict(node_params or {})
        self._serving: list[Any] = []
        self.outputs: dict[str, type] = {}

    @classmethod
    def of(cls, bus: Bus, log: ServiceLog, scenario: Scenario, params: HandParams) -> NodeContext:
        """The context of the service on ``bus``: its hand's graph (``QDD_GRAPH``, else
        compose.yaml's for the hand's fingers)."""
        return cls(bus, log, node_graph(bus.cfg, params.n_fingers), scenario, params)

    # -- parameters -----------------------------------------------------------------------
    def param(self, name: str, default: float | str) -> Any:
        """The node parameter ``name``: ``--param NAME=V``, else the graph block's
        ``params``, else ``default``; converted to ``default``'s type (ConfigError if not)."""
        raw: Any = self._given.get(name)
        src = f"--param {name}"
        if raw is None and self.declared is not None:
            raw, src = self.declared.params.get(name), f"x-qddhand params.{name}"
        if raw is None:
            return default
        try:
            return type(default)(raw)
        except (TypeError, ValueError):
            kind = type(default).__name__
            raise ConfigError(f"node {self.name}: {src} = {raw!r}: expected a {kind}") from None

    # -- declarations ---------------------------------------------------------------------
    def input(
        self,
        name: str,
        key: str,
        msg_type: type,
        *,
        every: int = 1,
        lag: int = 0,
        sampled: bool | None = None,
        after_barrier: bool = True,
        capacity: int = 4096,
        on_refuse: Callable[[], None] | None = None,
    ) -> Input:
        """An input stream, ``key`` under ``hand/{id}/``: with ``*`` for the finger, one
        message per finger and tick from each finger's publisher (``finger/*/encoder``);
        with ``{finger}``, this per-finger node's own finger's (``finger/{finger}/command``);
        with neither, one message per tick for the hand (``rotor``; a message with
        per-finger rows must have this hand's). Lockstep: at tick k the node needs tick
        k - ``lag``'s message when that tick is a multiple of ``every``; ``sampled`` (default:
        ``every`` > 1): it reads only those ticks, the others dropped silently.
        ``after_barrier``: the first may take as long as physics' start barrier;
        ``capacity``: the receive queue, messages; ``on_refuse``: called for each realtime
        message refused (stale, future, another finger's)."""
        self._check_type(key, msg_type, "input")
        own = "{finger}" in key
        if own:
            if self.finger is None:
                raise ConfigError(f"node {self.name}: input {key}: {{finger}} needs --finger N")
            key = key.replace("{finger}", str(self.finger))
        if self.declared is not None and not any(_covers(i.key, key) for i in self.declared.inputs):
            raise ConfigError(
                f"node {self.name}: input {key} is not among its graph inputs"
                f" ({', '.join(i.key for i in self.declared.inputs) or 'none'})"
            )
        per_finger = bool(_FINGER_WILDCARD.search(key))
        if per_finger:
            fingers: tuple[int, ...] = self.fingers
            sources = self.graph.sources(key, fingers)
        else:  # one publisher: of this finger's stream, or of the hand's
            fingers = (self.finger if self.finger is not None else 0,)
            sources = {fingers[0]: self.graph.publisher(key)}
        impedance = self.scenario.impedance_every
        if self.clock == "lockstep" and key.endswith("/encoder") and every % impedance:
            raise ConfigError(
                f"node {self.name}: input {key}: lockstep publishes it every {impedance} ticks;"
                f" every={every} must be a multiple (or read {key}/** for every tick)"
            )
        return Input(
            name,
            f"{keys.hand(self.hand_id)}/{key}",
            msg_type,
            fingers,
            sources,
            lag=lag,
            every=every,
            sampled=every > 1 if sampled is None else sampled,
            after_barrier=after_barrier,
            hand_level=not per_finger and not own,
            capacity=capacity,
            on_refuse=on_refuse,
            n_fingers=self.params.n_fingers,
        )

    def publisher(self, key: str, msg_type: type) -> Publisher:
        """A publisher of ``msg_type`` messages on ``key`` under ``hand/{id}/`` (its
        ``put(msg)`` sends one): one of its graph outputs, or its own ``event/NAME``. A user
        type's schema is served from now on."""
        self._check_type(key, msg_type, "output")
        if key == f"event/{self.name}":
            if msg_type is not m.Event:
                raise ConfigError(f"node {self.name}: {key} carries events (messages.Event)")
            return self.bus.publisher(f"{keys.hand(self.hand_id)}/{key}")
        if self.declared is not None:
            mine = [o for o in self.declared.outputs if _covers(o.key, key)]
            if not mine:
                raise ConfigError(
                    f"node {self.name}: output {key} is not among its graph outputs"
                    f" ({', '.join(o.key for o in self.declared.outputs) or 'none'})"
                )
            if mine[0].type != msg_type.NAME:
                raise ConfigError(
                    f"node {self.name}: output {key} publishes {msg_type.NAME}, the graph"
                    f" declares {mine[0].type}"
                )
        owner = [n for n in self.graph.publishers(key) if n != self.name]
        if owner:
            raise ConfigError(f"node {self.name}: output {key}: {owner[0]} publishes it")
        if msg_type.NAME not in BUILTIN_TYPES:
            try:  # what a reader will make of its schema
                parse_reply(schema_reply(msg_type, key), key)
            except ProtoError as e:
                raise ConfigError(f"node {self.name}: output {key}: {e}") from None
            if self.bus.session is not None:  # (None: a dry build, node_runner.check_node)
                serving = serve_schema(self.bus.session, self.hand_id, key, msg_type)
                self._serving.append(serving)
        self.outputs[key] = msg_type
        return self.bus.publisher(f"{keys.hand(self.hand_id)}/{key}")

    def queryable(self, key: str) -> Queryable:
        """A queryable on ``key`` under ``hand/{id}/``, one the graph says this node serves
        (its ``serves``); its queries are drained in ``step``."""
        if self.declared is not None and key not in self.declared.serves:
            raise ConfigError(
                f"node {self.name}: serves {key}, which its graph block does not list"
                f" (serves: {', '.join(self.declared.serves) or 'none'})"
            )
        return self.bus.queryable(f"{keys.hand(self.hand_id)}/{key}")

    def check_outputs(self) -> None:
        """After the node is built: every output the graph declares for it has a publisher
        (a replacement coordinator that publishes no commands is refused)."""
        if self.declared is None:
            return
        for o in self.declared.outputs:
            if not any(_covers(o.key, k) or _covers(k, o.key) for k in self.outputs):
                raise ConfigError(
                    f"node {self.name}: the graph declares output {o.key} ({o.type}) but the"
                    " node publishes nothing on it"
                )

    def _check_type(self, key: str, msg_type: Any, what: str) -> None:
        if not is_message_type(msg_type):
            raise ConfigError(
                f"node {self.name}: {what} {key}: {msg_type!r} is not a declared message type"
                " (declare it with @message: qddhand.api)"
            )
        clash = BUILTIN_TYPES.get(msg_type.NAME)
        if clash is not None and clash is not msg_type:
            raise ConfigError(
                f"node {self.name}: {what} {key}: message name {msg_type.NAME!r} is a built-in"
                " type's; give yours another name"
            )


def _covers(declared: str, key: str) -> bool:
    """Whether a graph key (with wildcards, its ``{finger}`` resolved) covers ``key``."""
    return zenoh.KeyExpr(declared).includes(zenoh.KeyExpr(key.replace("{finger}", "0")))
