"""Running one node class as a service process: ``qddhand node MODULE:CLASS`` (design §3.4).

:func:`load_node_class` finds the class (``package.module:Class`` on the import path, or
``path/to/file.py:Class``, whose directory goes on the import path so it can import its
neighbours) and checks it is a :class:`~qddhand.services.shell.node.Node`; every failure is one
:class:`~qddhand.services.errors.ConfigError` line. :func:`node_body` is the service body that
builds it from a :class:`~qddhand.services.shell.context.NodeContext` and drives it like any
built-in service: the same drivers, health, deadlines, liveliness token and end of session.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from qddhand.scenarios import plugins
from qddhand.scenarios.loader import load_scenario
from qddhand.services.errors import ConfigError
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.context import NodeContext
from qddhand.services.shell.drivers import Driver
from qddhand.services.shell.log import ServiceLog
from qddhand.services.shell.node import Node
from qddhand.services.shell.params import hand_params, node_graph
from qddhand.services.shell.security import acl
from qddhand.services.shell.security.profile import identity


def default_name(cls: type) -> str:
    """A node class's name in the graph: its ``name`` attribute, else its class name in
    snake case (``SlipDetector`` -> ``slip_detector``)."""
    given = getattr(cls, "name", None)
    if isinstance(given, str) and given:
        return given
    return re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).lower()


def _module_of(where: str) -> object:
    if where.endswith(".py") or "/" in where:
        path = Path(where)
        if not path.is_file():
            raise ConfigError(f"node {where}: no such file")
        name = f"qddhand_node_{re.sub(r'[^A-Za-z0-9_]', '_', str(path.resolve()))}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"node {where}: not a Python file")
        sys.path.insert(0, str(path.resolve().parent))  # its neighbours import as modules
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        loader = spec.loader
        run: Callable[[], object] = lambda: loader.exec_module(module)  # noqa: E731
    else:
        module = None
        run = lambda: importlib.import_module(where)  # noqa: E731
    try:
        got = run()
    except ModuleNotFoundError as e:
        raise ConfigError(f"node {where}: module not found ({e})") from None
    except Exception as e:  # the user's module failed while it was imported
        raise ConfigError(f"node {where}: importing it failed: {type(e).__name__}: {e}") from None
    return module if module is not None else got


def _installed(spec: str) -> object:
    """The node class an installed package declares as entry point ``spec`` of group
    ``qddhand.nodes``; ConfigError naming the group when none does."""
    try:
        ep = plugins.find(plugins.NODES_GROUP, spec, ())
        if ep is None:
            raise ConfigError(
                f"node {spec!r}: expected MODULE:CLASS, path/to/file.py:CLASS or an installed"
                f" node's name; {plugins.pip_hint(plugins.NODES_GROUP, spec)}"
            )
        return plugins.load(ep)
    except plugins.PluginError as e:
        raise ConfigError(str(e)) from None


def load_node_class(spec: str) -> type[Node]:
    """The node class of ``MODULE:CLASS``, ``FILE.py:CLASS`` or an installed node's name
    (entry point group ``qddhand.nodes``); ConfigError (one line)."""
    where, sep, name = spec.rpartition(":")
    if not sep:
        cls: object = _installed(spec)
    elif not where or not name.isidentifier():
        raise ConfigError(f"node {spec!r}: expected MODULE:CLASS or path/to/file.py:CLASS")
    else:
        cls = getattr(_module_of(where), name, None)
    if cls is None:
        raise ConfigError(f"node {spec}: {where} has no {name}")
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ConfigError(
            f"node {spec}: {name} is not a node (a subclass of qddhand.api.Node with a"
            " step(tick) method)"
        )
    return cls


class _DryPublisher:
    """A publisher of :func:`check_node`'s dry build: it sends nothing."""

    def __init__(self, key: str) -> None:
        self.key, self.count, self.busy_s = key, 0, 0.0

    def put(self, msg: object) -> None:
        raise ConfigError(f"{self.key}: a node publishes from step(), not while it is built")


class _DryBus:
    """What a node's constructor uses of the bus, connected to nothing (:func:`check_node`)."""

    session = None

    def __init__(self, cfg: ServiceConfig, log: ServiceLog) -> None:
        self.cfg, self.log, self.name = cfg, log, cfg.name

    def publisher(self, key: str, remote_only: bool = False) -> _DryPublisher:
        return _DryPublisher(key)

    def queryable(self, key: str, capacity: int = 64) -> object:
        raise ConfigError(f"node {self.name}: a node may not serve queries ({key})")


def build_node(cls: type[Node], ctx: NodeContext) -> Node:
    """``cls(ctx)``, its outputs checked against the graph (ConfigError: one line)."""
    try:
        node = cls(ctx)
    except ConfigError:
        raise
    except Exception as e:  # the user's constructor failed
        raise ConfigError(f"node {ctx.name}: {cls.__name__}(ctx) failed: {e}") from None
    ctx.check_outputs()
    return node


def check_node(
    cls: type[Node], cfg: ServiceConfig, log: ServiceLog, node_params: Mapping[str, str]
) -> None:
    """Build node ``cls`` as ``cfg`` would run it, connected to nothing: what its
    constructor declares is checked against the graph before any process starts
    (``qddhand run``): an undeclared message type, a key the graph does not give it, an
    output the graph declares that it does not publish. ConfigError: one line."""
    scenario = load_scenario(cfg.scenario, cfg.overrides())
    params = hand_params(cfg, scenario)
    graph = node_graph(cfg, params.n_fingers)
    bus: Any = _DryBus(cfg, log)
    build_node(cls, NodeContext(bus, log, graph, scenario, params, node_params=node_params))


def node_body(
    cls: type[Node], node_params: Mapping[str, str]
) -> Callable[[ServiceConfig, Bus, ServiceLog], None]:
    """The service body that builds node ``cls`` (its graph checked: a lockstep node must be
    declared in it, physics' start barrier waits for it) and runs it."""

    def body(cfg: ServiceConfig, bus: Bus, log: ServiceLog) -> None:
        scenario = load_scenario(cfg.scenario, cfg.overrides())
        params = hand_params(cfg, scenario)
        graph = node_graph(cfg, params.n_fingers)
        if cfg.clock == "lockstep" and cfg.name not in graph.nodes:
            raise ConfigError(
                f"node {cfg.name}: a lockstep node must be in the graph before the start (an"
                " x-qddhand block with barrier: true in a compose overlay): physics' start"
                " barrier waits for it. Realtime nodes may join a running stack."
            )
        node = build_node(
            cls, NodeContext(bus, log, graph, scenario, params, node_params=node_params)
        )
        if cfg.profile == "secure" and identity(cfg) == acl.OPERATOR:
            log.warning(
                "secure profile: this node is in no graph the router admits, so it"
                " authenticates as operator, which publishes nothing: its outputs reach no one"
                " (declare it in an overlay, make its credentials with qddhand certs init -f,"
                " and start the stack with that overlay)",
                node=cfg.name,
            )
        if not node.ends_with:
            node.ends_with = graph.clock  # it ends with the session (none: until stopped)
        driver = Driver(bus, log, node, scenario.dt_s, scenario.n_ticks)
        bus.declare_token()
        log.info("running", node=cls.__name__, clock=cfg.clock, period_s=driver.period_s)
        driver.run()

    return body
