"""Rate-limited log events: one emission per key per interval, suppressed repeats counted and reported."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any, Protocol


class Logger(Protocol):
    """What RateLimitedLog needs of a logger: structlog's bound loggers (and their lazy proxy) have it."""

    def log(self, level: int, event: str, *args: Any, **kw: Any) -> Any: ...


@dataclass(slots=True)
class _Window:
    emitted_at: float
    suppressed: int = 0


class RateLimitedLog:
    """Logs an event at most once per key per `interval` seconds; repeats in between are counted, not logged.

    For anything that can repeat at the rate of its cause — a client flooding the control socket, a device
    answering every poll with the same garbage — where one line per state change is not available. The first
    occurrence of a key is logged at once; later ones inside the interval only count; the next one logged
    after the interval carries `repeated=N` (the occurrences suppressed since the last emission), so nothing
    is lost but the volume:

        limited = RateLimitedLog(structlog.get_logger(), interval=10.0)
        limited.warning("control client refused", key="busy", clients=16)

    The key defaults to the event text; pass `key=` to group differently (per device, per peer, per error
    kind). At most `max_keys` keys are remembered (the oldest are forgotten first), so keys built from
    untrusted input cost bounded memory. `clock` is injectable for tests. Not thread-safe: use it on the loop.
    """

    def __init__(self, logger: Logger, interval: float = 10.0, *, max_keys: int = 256,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if interval < 0 or max_keys < 1:
            raise ValueError("interval must be >= 0 and max_keys >= 1")
        self.interval = interval
        self._logger = logger
        self._max_keys = max_keys
        self._clock = clock
        self._windows: dict[Hashable, _Window] = {}
        self.emitted = 0
        self.suppressed = 0

    def log(self, level: int, event: str, *, key: Hashable = None, **fields: Any) -> bool:
        """Log `event` with `fields` unless its key was logged less than `interval` ago; True if it was logged."""
        key = event if key is None else key
        now = self._clock()
        window = self._windows.get(key)
        if window is not None and now - window.emitted_at < self.interval:
            window.suppressed += 1
            self.suppressed += 1
            return False
        if window is not None and window.suppressed:
            fields["repeated"] = window.suppressed
        self._windows.pop(key, None)  # re-insert: dict order stays oldest emission first
        self._windows[key] = _Window(now)
        self._forget_oldest()
        self.emitted += 1
        self._logger.log(level, event, **fields)
        return True

    def info(self, event: str, *, key: Hashable = None, **fields: Any) -> bool:
        """log() at INFO."""
        return self.log(logging.INFO, event, key=key, **fields)

    def warning(self, event: str, *, key: Hashable = None, **fields: Any) -> bool:
        """log() at WARNING."""
        return self.log(logging.WARNING, event, key=key, **fields)

    def error(self, event: str, *, key: Hashable = None, **fields: Any) -> bool:
        """log() at ERROR."""
        return self.log(logging.ERROR, event, key=key, **fields)

    def pending(self) -> dict[Hashable, int]:
        """Keys with repeats suppressed since their last emission, and how many (e.g. to report at exit)."""
        return {k: w.suppressed for k, w in self._windows.items() if w.suppressed}

    def _forget_oldest(self) -> None:
        while len(self._windows) > self._max_keys:
            del self._windows[next(iter(self._windows))]
