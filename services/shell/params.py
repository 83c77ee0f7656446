"""Loading the hand parameters of a service: ``--params`` if given, else the scenario's
``hand``, else the paper's two-finger hand."""

from __future__ import annotations

from qddhand.hand_model.errors import HandModelError
from qddhand.hand_model.params import HandParams, load_params
from qddhand.scenarios.loader import Scenario, load_scenario
from qddhand.services.errors import ConfigError
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.graph import Graph
from qddhand.services.shell.topology import service_graph


def hand_source(cfg: ServiceConfig, scenario: Scenario | None = None) -> str:
    """Where the hand comes from: ``--params``, else the ``hand`` of ``scenario`` (default:
    cfg's scenario with its ``--set`` overrides); "" = the paper's hand."""
    if cfg.params:
        return cfg.params
    if scenario is None:
        scenario = load_scenario(cfg.scenario, cfg.overrides())
    return scenario.hand


def hand_params(cfg: ServiceConfig, scenario: Scenario | None = None) -> HandParams:
    """The hand parameters of :func:`hand_source`; ConfigError names the source."""
    source = hand_source(cfg, scenario)
    try:
        return load_params(source or None)
    except HandModelError as e:
        raise ConfigError(f"hand parameters {source or '(defaults)'}: {e}") from None


def node_graph(cfg: ServiceConfig, n_fingers: int) -> Graph:
    """The graph of the service's hand (``QDD_GRAPH``, else compose.yaml's for ``n_fingers``
    fingers, its serial profile with ``serial_boards``)."""
    return service_graph(cfg.graph, ("serial",) * cfg.serial_boards, n_fingers)
