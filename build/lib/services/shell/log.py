"""Structured logging: one logfmt line per event, always naming the service."""

from __future__ import annotations

import logging
import sys
import time


class _Logfmt(logging.Formatter):
    def __init__(self, service: str) -> None:
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        t = time.strftime("%H:%M:%S", time.localtime(record.created))
        fields = "".join(f" {k}={v}" for k, v in getattr(record, "fields", {}).items())
        msg = record.getMessage().replace('"', "'")
        return (
            f"{t}.{int(record.msecs):03d} {record.levelname.lower():7s} service={self.service} "
            f'msg="{msg}"{fields}'
        )


class ServiceLog(logging.LoggerAdapter):
    """``log.info("started", tick=3)`` -> ``... service=foc0 msg="started" tick=3``."""

    def process(self, msg, kwargs):
        fields = {k: kwargs.pop(k) for k in list(kwargs) if k not in ("exc_info", "stack_info")}
        kwargs["extra"] = {"fields": fields}
        return msg, kwargs


def service_log(service: str, level: str = "info") -> ServiceLog:
    logger = logging.getLogger(f"qddhand.{service}")
    logger.handlers.clear()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Logfmt(service))
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    logger.propagate = False
    return ServiceLog(logger, {})
