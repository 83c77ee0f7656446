"""Loading the hand parameters of a service (the paper's hand unless --params is given)."""

from __future__ import annotations

from hand_model.errors import HandModelError
from hand_model.params import HandParams, load_params
from services.errors import ConfigError
from services.shell.config import ServiceConfig


def hand_params(cfg: ServiceConfig) -> HandParams:
    try:
        return load_params(cfg.params or None)
    except HandModelError as e:
        raise ConfigError(f"hand parameters {cfg.params or '(defaults)'}: {e}") from None
