"""Logging configuration: the one process-global of gatewayd, set once by the daemon or the CLI."""

from __future__ import annotations

import logging
import sys

import structlog


def configure(*, json: bool | None = None, level: int = logging.INFO) -> None:
    """JSON lines when stdout is not a terminal (journald, files), a readable console otherwise."""
    if json is None:
        json = not sys.stdout.isatty()
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if json else structlog.dev.ConsoleRenderer(colors=False)
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stdout),
        cache_logger_on_first_use=False,
    )
    # pymodbus logs every failed connect and frame error itself; gatewayd logs each state change once instead.
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


def reset() -> None:
    """Back to structlog's defaults (used by the test suite between tests)."""
    structlog.reset_defaults()
