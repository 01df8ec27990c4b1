"""One timer for a whole Gateway: every device's poll slots and every freshness deadline wake the loop together.

A device task used to own a loop timer per cycle and a freshness watcher task of its own; with six devices the
loop woke for each of them separately, a few hundred times a second, on a board whose one core the ROS nodes
share. Here every due instant goes into one heap and one `call_at` handle is armed for the earliest: when it
fires, everything due within COALESCE of it is served in the same loop turn. Poll grids are aligned to
multiples of their period (gatewayd/runtime/keeper.py, `Grid`), so devices polled at 50 ms and 100 ms share
every second wake-up; a freshness deadline may be served up to its `slack` late, so it rides along its device's
next poll slot instead of waking the loop on its own.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass

import structlog

log = structlog.get_logger()

COALESCE = 0.001  # seconds: entries due this close after the earliest are served by the same wake-up


@dataclass(slots=True)
class Entry:
    """One due instant: `callback` runs on the loop at `when` (loop time), or up to `slack` later."""

    when: float
    deadline: float  # when + slack: the latest it may be served, what the timer is armed for
    callback: Callable[[], None]
    cancelled: bool = False

    def cancel(self) -> None:
        """Never run it."""
        self.cancelled = True


class Scheduler:
    """The Gateway's timer: `at(when, callback)` and `sleep_until(when)`, served by one loop timer.

    A few entries per device (its next poll slot, its freshness deadline): a plain list scanned per wake-up
    is cheaper than a heap at that size, and lets an entry be served early by its own time but armed for by
    its deadline."""

    def __init__(self) -> None:
        self._entries: list[Entry] = []
        self._timer: asyncio.TimerHandle | None = None
        self._armed_for = math.inf
        self._loop: asyncio.AbstractEventLoop | None = None
        self.wakeups = 0  # timer fires, for `gatewayctl status` and the benchmarks

    def _running(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        return self._loop

    def time(self) -> float:
        """The loop's clock, the one `when` is on."""
        return self._running().time()

    def at(self, when: float, callback: Callable[[], None], *, slack: float = 0.0) -> Entry:
        """Run `callback()` (cheap, non-blocking) at loop time `when`, or up to `slack` later with other work."""
        entry = Entry(when, when + max(0.0, slack), callback)
        self._entries.append(entry)
        if entry.deadline < self._armed_for:
            self._arm(entry.deadline)
        return entry

    def sleep_until(self, when: float) -> asyncio.Future[None]:
        """A future resolved at loop time `when` (resolve it earlier yourself to wake up early)."""
        future: asyncio.Future[None] = self._running().create_future()
        self.at(when, lambda: _resolve(future))
        return future

    def _arm(self, when: float) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._armed_for = when
        self._timer = self._running().call_at(when, self._fire)

    def _fire(self) -> None:
        self._timer, self._armed_for = None, math.inf
        self.wakeups += 1
        horizon = self._running().time() + COALESCE
        due = [e for e in self._entries if e.when <= horizon]
        self._entries = [e for e in self._entries if e.when > horizon and not e.cancelled]
        try:
            for entry in due:
                if not entry.cancelled:
                    try:
                        entry.callback()  # may add entries (a grid's next slot), arming the timer anew
                    except Exception:  # one bad callback must not stop every device's timer
                        log.exception("scheduler callback failed", callback=repr(entry.callback))
        finally:
            if self._entries:
                earliest = min(e.deadline for e in self._entries)
                if self._timer is None or earliest < self._armed_for:
                    self._arm(earliest)

    def close(self) -> None:
        """Forget everything pending (the Gateway stopped)."""
        if self._timer is not None:
            self._timer.cancel()
        self._timer, self._armed_for, self._entries = None, math.inf, []


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
