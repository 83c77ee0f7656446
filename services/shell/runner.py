"""The common life of a service process: config, one session, the loop, clean exit codes.

Exit codes: 0 done or stopped by SIGTERM/SIGINT; 2 configuration or other service error;
3 a participant vanished; 4 a wait timed out. Errors are one log line, never a traceback.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from qddhand.scenarios.errors import ScenarioError
from qddhand.services.errors import ParticipantLost, ServiceError, Stopping, WaitTimeout
from qddhand.services.shell.bus import Bus
from qddhand.services.shell.config import ServiceConfig
from qddhand.services.shell.episodes import EpisodeServer
from qddhand.services.shell.log import ServiceLog, service_log

EXIT_OK, EXIT_ERROR, EXIT_LOST, EXIT_TIMEOUT = 0, 2, 3, 4


def run_service(
    cfg: ServiceConfig,
    body: Callable[[ServiceConfig, Bus, ServiceLog], None],
    router: bool = False,
) -> int:
    """Open the bus, run ``body(cfg, bus, log)``, close the session on every path; with
    ``cfg.episodes`` (not the router) one session per episode request instead
    (:mod:`qddhand.services.shell.episodes`)."""
    log = service_log(cfg.name, cfg.log_level)
    code = EXIT_OK
    if cfg.nice:
        os.nice(cfg.nice)
    try:
        if cfg.episodes and not router:
            log.info("started", hand=cfg.hand_id, clock=cfg.clock, episodes="yes")
            EpisodeServer(cfg, body, log).serve()
            log.info("stopped")
            return EXIT_OK
        with Bus(cfg, log, router=router) as bus:
            log.info(
                "started",
                hand=cfg.hand_id,
                clock=cfg.clock,
                connect=",".join(cfg.connect),
                nice=os.nice(0),
            )
            try:
                body(cfg, bus, log)
            except Stopping as e:
                log.info("stopping", reason=str(e))
    except ParticipantLost as e:
        log.error(str(e))
        code = EXIT_LOST
    except WaitTimeout as e:
        log.error(str(e))
        code = EXIT_TIMEOUT
    except (ServiceError, ScenarioError) as e:
        log.error(str(e))
        code = EXIT_ERROR
    else:
        log.info("stopped")
    return code
