"""The graph: which node reads and publishes what, declared once in compose.yaml (design §7.1).

Every service of compose.yaml that is a node of the middleware carries an ``x-qddhand:``
block; a service without one (the router) is only a process. The block::

    x-qddhand:
      finger: 1                      # a per-finger node: {finger} in its keys is this
      inputs:                        # key (under hand/{id}/, Zenoh wildcards): message name
        rotor: rotor
        finger/{finger}/command: {type: command, lag: 1}
        finger/*/board: {type: encoder, optional: true}
      outputs:
        finger/{finger}/encoder: encoder
        rotor: {type: rotor, lead: 1}  # published at step k for tick k + 1 (the clock)
      serves: [control]              # queryables it answers
      barrier: true                  # lockstep participant: physics waits for it at tick 0,
                                     # the recording's session ends when it has gone
      clock: true                    # the node that steps the world (physics)
      records: true                  # a recorder: physics waits for it when recording
      sched: loop                    # loop (default) or background (nice 10: no loop waits)
      health: false                  # publishes no health (the viewer)
      params: {threshold: 0.5}       # the node's own parameters (NodeContext.param)

A message name is a built-in one (``encoder``, ``command``, ...: proto.messages) or a user
type's (``@message("slip_estimate", ...)``), whose schema its publisher serves at run time
(:func:`qddhand.proto.keys.schema`). Every node also publishes ``health/NAME`` and ``event/NAME``.

:meth:`Graph.check` refuses an inconsistent graph with one line naming node and key: an input
nobody publishes (unless ``optional``), two publishers of one key, a type that differs between
publisher and subscriber or from the wire contract's, an unknown type, a lockstep cycle with
no lag. The services read the resolved graph from ``QDD_GRAPH`` (JSON, what ``qddhand run``
passes them) or, without it, from compose.yaml for their hand's finger count.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping
from typing import Any

import zenoh

from qddhand.proto import keys
from qddhand.proto import messages as m
from qddhand.services.errors import ConfigError

BLOCK = "x-qddhand"
SCHEDS = ("loop", "background")
#: message name -> class, of the wire contract's own types
BUILTIN_TYPES: dict[str, type] = {cls.NAME: cls for cls in m.ALL_MESSAGES}
_BLOCK_FIELDS = {
    "finger",
    "inputs",
    "outputs",
    "serves",
    "barrier",
    "clock",
    "records",
    "sched",
    "health",
    "params",
}
_PORT_FIELDS = {"type", "lag", "lead", "optional"}


@dataclasses.dataclass(frozen=True)
class Port:
    """One declared stream of a node: ``key`` under ``hand/{id}/`` (templates resolved),
    ``type`` a message name. Inputs: ``lag`` (lockstep: at tick k the node needs tick k -
    lag), ``optional`` (no publisher is no error). Outputs: ``lead`` (published at step k for
    tick k + lead)."""

    key: str
    type: str
    lag: int = 0
    lead: int = 0
    optional: bool = False


@dataclasses.dataclass(frozen=True)
class GraphNode:
    """One node of the graph (see the module docstring for the fields)."""

    name: str
    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    serves: tuple[str, ...] = ()
    finger: int | None = None
    barrier: bool = False
    clock: bool = False
    records: bool = False
    sched: str = "loop"
    health: bool = True
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _intersect(a: str, b: str) -> bool:
    return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


def _where(source: str, name: str) -> str:
    return f"{source}: services.{name}.{BLOCK}"


def _ports(raw: Any, where: str, finger: int | None, inputs: bool) -> tuple[Port, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: must be a mapping of key: message type")
    out = []
    for key, given in raw.items():
        at = f"{where}.{key}"
        spec = {"type": given} if isinstance(given, str) else given
        if not isinstance(spec, Mapping) or not isinstance(spec.get("type"), str):
            raise ConfigError(f"{at}: needs a message type (a name, or {{type: NAME, ...}})")
        bad = sorted(set(spec) - _PORT_FIELDS)
        if bad:
            raise ConfigError(f"{at}.{bad[0]}: unknown field (known: {', '.join(_PORT_FIELDS)})")
        if "{finger}" in str(key) and finger is None:
            raise ConfigError(f"{at}: {{finger}} in a key needs the block's finger: N")
        k = str(key).replace("{finger}", str(finger))
        try:
            zenoh.KeyExpr(f"{keys.ROOT}/h0/{k}")
        except Exception as e:  # zenoh raises ZError
            raise ConfigError(f"{at}: not a key expression ({e})") from None
        lag, lead = spec.get("lag", 0), spec.get("lead", 0)
        for what, v in (("lag", lag), ("lead", lead)):
            if type(v) is not int or v < 0:
                raise ConfigError(f"{at}.{what}: must be an integer >= 0 (got {v!r})")
        if (lead and inputs) or (lag and not inputs):
            raise ConfigError(f"{at}: lag is an input's, lead an output's")
        out.append(Port(k, spec["type"], lag, lead, bool(spec.get("optional", False))))
    return tuple(out)


def parse_node(name: str, block: Any, source: str = "compose.yaml") -> GraphNode:
    """The node of service ``name`` from its ``x-qddhand`` block (ConfigError naming the
    file, the service and the field)."""
    where = _where(source, name)
    if not isinstance(block, Mapping):
        raise ConfigError(f"{where}: must be a mapping")
    bad = sorted(set(block) - _BLOCK_FIELDS)
    if bad:
        raise ConfigError(
            f"{where}.{bad[0]}: unknown field (known: {', '.join(sorted(_BLOCK_FIELDS))})"
        )
    finger = block.get("finger")
    if finger is not None and (type(finger) is not int or not 0 <= finger < m.MAX_FINGERS):
        raise ConfigError(f"{where}.finger: must be 0 to {m.MAX_FINGERS - 1} (got {finger!r})")
    sched = block.get("sched", "loop")
    if sched not in SCHEDS:
        raise ConfigError(f"{where}.sched: must be one of {', '.join(SCHEDS)} (got {sched!r})")
    serves = block.get("serves") or []
    if not isinstance(serves, list) or not all(isinstance(s, str) for s in serves):
        raise ConfigError(f"{where}.serves: must be a list of keys")
    params = block.get("params") or {}
    if not isinstance(params, Mapping) or not all(
        isinstance(v, (int, float, str, bool)) for v in params.values()
    ):
        raise ConfigError(f"{where}.params: must be a mapping of name: number or string")
    flags = {}
    for f in ("barrier", "clock", "records", "health"):
        v = block.get(f, f == "health")
        if not isinstance(v, bool):
            raise ConfigError(f"{where}.{f}: must be true or false (got {v!r})")
        flags[f] = v
    return GraphNode(
        name=name,
        inputs=_ports(block.get("inputs"), f"{where}.inputs", finger, inputs=True),
        outputs=_ports(block.get("outputs"), f"{where}.outputs", finger, inputs=False),
        serves=tuple(serves),
        finger=finger,
        sched=sched,
        params=dict(params),
        **flags,
    )


class Graph:
    """The nodes of one hand's graph (base service names), with the queries the services,
    the launcher and the tools make of it."""

    def __init__(self, nodes: Iterable[GraphNode]) -> None:
        self.nodes: dict[str, GraphNode] = {n.name: n for n in nodes}

    @classmethod
    def from_services(cls, services: Mapping[str, Any], source: str = "compose.yaml") -> Graph:
        """The graph of compose services (raw mappings): those with an ``x-qddhand`` block."""
        return cls(
            parse_node(name, s[BLOCK], source)
            for name, s in services.items()
            if isinstance(s, Mapping) and BLOCK in s
        )

    # -- transport ----------------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps([n.to_dict() for n in self.nodes.values()], separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> Graph:
        try:
            rows = json.loads(text)
            return cls(
                GraphNode(
                    **{
                        **r,
                        "inputs": tuple(Port(**p) for p in r["inputs"]),
                        "outputs": tuple(Port(**p) for p in r["outputs"]),
                        "serves": tuple(r["serves"]),
                    }
                )
                for r in rows
            )
        except (ValueError, TypeError, KeyError) as e:
            raise ConfigError(f"QDD_GRAPH is not a graph qddhand wrote ({e})") from None

    # -- queries ------------------------------------------------------------------------
    def node(self, name: str) -> GraphNode:
        try:
            return self.nodes[name]
        except KeyError:
            known = ", ".join(self.nodes) or "none"
            raise ConfigError(f"no node {name!r} in the graph (its nodes: {known})") from None

    def publishers(self, key: str) -> list[str]:
        """The nodes with an output intersecting ``key`` (a suffix under hand/{id}/)."""
        return [
            n.name for n in self.nodes.values() if any(_intersect(o.key, key) for o in n.outputs)
        ]

    def publisher(self, key: str) -> str:
        """The one node publishing ``key``; ConfigError when none does."""
        who = self.publishers(key)
        if not who:
            raise ConfigError(f"no node of the graph publishes {key}")
        return who[0]

    def sources(self, key: str, fingers: Iterable[int]) -> dict[int, str]:
        """finger -> the node publishing ``key`` with ``*`` (or ``{finger}``) as that finger."""
        return {
            f: self.publisher(key.replace("*", str(f), 1).replace("{finger}", str(f)))
            for f in fingers
        }

    def readers(self, name: str) -> list[str]:
        """The lockstep participants (``barrier``) other than ``name`` with an input that
        one of ``name``'s outputs publishes."""
        outs = [o.key for o in self.nodes[name].outputs] if name in self.nodes else []
        return [
            n.name
            for n in self.nodes.values()
            if n.barrier
            and n.name != name
            and any(_intersect(i.key, o) for i in n.inputs for o in outs)
        ]

    @property
    def barrier(self) -> list[str]:
        """Lockstep participants (physics waits for them at tick 0), the clock's included."""
        return [n.name for n in self.nodes.values() if n.barrier]

    @property
    def clock(self) -> str:
        """The node that steps the world (physics); '' in a graph without one (a real hand)."""
        return next((n.name for n in self.nodes.values() if n.clock), "")

    @property
    def recorders(self) -> list[str]:
        return [n.name for n in self.nodes.values() if n.records]

    @property
    def reporting(self) -> list[str]:
        """Nodes that publish health (a row in ``qddhand status``)."""
        return [n.name for n in self.nodes.values() if n.health]

    def publishes(self, name: str) -> tuple[str, ...]:
        """Key suffixes node ``name`` publishes on: its outputs, health and events."""
        n = self.node(name)
        return (f"health/{name}", *(o.key for o in n.outputs), f"event/{name}")

    # -- consistency --------------------------------------------------------------------
    def check(self) -> Graph:
        """This graph if it is consistent; ConfigError (one line: node and key) if not."""
        outs = [(n.name, o) for n in self.nodes.values() for o in n.outputs]
        known = set(BUILTIN_TYPES) | {o.type for _, o in outs}
        for i, (a, oa) in enumerate(outs):
            contract = _contract_type(oa.key)
            if contract is not None and contract != oa.type:
                raise ConfigError(
                    f"node {a}: output {oa.key} has type {oa.type}, the wire contract's is"
                    f" {contract}"
                )
            for b, ob in outs[i + 1 :]:
                if a != b and _intersect(oa.key, ob.key):
                    raise ConfigError(
                        f"node {b}: output {ob.key}: {a} publishes it too ({oa.key}); a key has one"
                        " publisher (replace or drop the other node)"
                    )
        for n in self.nodes.values():
            for i in n.inputs:
                if i.type not in known:
                    raise ConfigError(
                        f"node {n.name}: input {i.key}: unknown message type {i.type!r}"
                    )
                pubs = [(p, o) for p, o in outs if _intersect(o.key, i.key)]
                if not pubs and not i.optional:
                    raise ConfigError(f"node {n.name}: input {i.key}: no node publishes it")
                for p, o in pubs:
                    if o.type != i.type:
                        raise ConfigError(
                            f"node {n.name}: input {i.key} has type {i.type}, its publisher {p}"
                            f" publishes {o.key} as {o.type}"
                        )
        self._check_cycles()
        return self

    def _check_cycles(self) -> None:
        """A cycle of lockstep nodes whose every edge has lag 0 and lead 0 would wait for
        itself: refused, naming a node and key on it."""
        edges: dict[str, list[tuple[str, str]]] = {}
        for n in self.nodes.values():
            if not n.barrier:
                continue
            for i in n.inputs:
                for p in self.nodes.values():
                    if not p.barrier:
                        continue
                    for o in p.outputs:
                        if _intersect(o.key, i.key) and i.lag == 0 and o.lead == 0:
                            edges.setdefault(p.name, []).append((n.name, i.key))
        state: dict[str, int] = {}

        def visit(u: str) -> None:
            state[u] = 1
            for v, key in edges.get(u, ()):
                if state.get(v) == 1:
                    raise ConfigError(
                        f"node {v}: input {key}: a lockstep cycle with no lag ({u} -> {v}); give"
                        " the input a lag or the output a lead"
                    )
                if v not in state:
                    visit(v)
            state[u] = 2

        for u in list(edges):
            if u not in state:
                visit(u)

    # -- printing -----------------------------------------------------------------------
    def describe(self) -> list[str]:
        """The graph as text: each node with its inputs and outputs, then each key's
        publisher and subscribers."""
        lines = []
        for n in self.nodes.values():
            flags = [f for f in ("barrier", "clock", "records") if getattr(n, f)]
            flags.append(n.sched)
            lines.append(f"{n.name}  [{', '.join(flags)}]")
            for i in n.inputs:
                extra = f", lag {i.lag}" * bool(i.lag) + ", optional" * i.optional
                lines.append(f"  in   {i.key}  ({i.type}{extra})")
            for o in n.outputs:
                lines.append(f"  out  {o.key}  ({o.type}{f', lead {o.lead}' * bool(o.lead)})")
            for s in n.serves:
                lines.append(f"  serves {s}")
        lines.append("")
        lines.append("keys:")
        for n in self.nodes.values():
            for o in n.outputs:
                subs = [
                    s.name
                    for s in self.nodes.values()
                    if any(_intersect(o.key, i.key) for i in s.inputs)
                ]
                lines.append(f"  {o.key}  {n.name} -> {', '.join(subs) or '(recorded only)'}")
        return lines


def _contract_type(key: str) -> str | None:
    """The wire contract's type name of a built-in key (None for a user key)."""
    probe = f"{keys.ROOT}/h0/{key.replace('**', 'x').replace('*', '0')}"
    try:
        return keys.message_type(probe).NAME
    except Exception:  # ProtoError: a key outside the built-in contract
        return None
