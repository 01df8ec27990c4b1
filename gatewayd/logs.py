"""Logging configuration: the one process-global of gatewayd, set once by the daemon or the CLI."""

from __future__ import annotations

import logging
import sys

import structlog

_HANDLER_NAME = "gatewayd-json"


def configure(*, json: bool | None = None, level: int = logging.INFO) -> None:
    """JSON lines when stdout is not a terminal (journald, files), a readable console otherwise.

    In JSON mode the standard library's loggers (asyncio, pymodbus, python-can) are rendered as the same JSON
    lines at WARNING and above, so nothing in the log is an unparseable line; the console leaves them alone.
    """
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
    _remove_stdlib_handler()
    if json:
        _route_stdlib(renderer)


def _route_stdlib(renderer: structlog.typing.Processor) -> None:
    formatter = structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=[
            structlog.stdlib.add_log_level,
            structlog.stdlib.add_logger_name,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
        ],
        processors=[
            structlog.stdlib.ProcessorFormatter.remove_processors_meta,
            structlog.processors.format_exc_info,
            renderer,
        ],
    )
    handler = logging.StreamHandler(sys.stdout)
    handler.name = _HANDLER_NAME
    handler.setFormatter(formatter)
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.WARNING)


def _remove_stdlib_handler() -> None:
    root = logging.getLogger()
    for handler in [h for h in root.handlers if h.name == _HANDLER_NAME]:
        root.removeHandler(handler)
        handler.close()


def reset() -> None:
    """Back to structlog's defaults (used by the test suite between tests)."""
    _remove_stdlib_handler()
    structlog.reset_defaults()
