"""Who may use a shared serial line next: one device at a time, earliest deadline first.

On an RS-485 line every request waits for the one before it. Devices keep their own poll periods; when
several are due, the one whose next deadline is nearest goes first, so a 10 ms I/O module is not starved by a
1 s energy meter that happened to ask first. A grant covers one request and its reply
(gatewayd/runtime/registers.py takes a turn per request), so a slow device's long read plan never holds the
line while a faster device's deadline passes.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager


class Arbiter:
    """Earliest-deadline-first mutual exclusion on the event loop (no threads)."""

    def __init__(self) -> None:
        self._busy = False
        self._waiting: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self.grants = 0

    @property
    def queued(self) -> int:
        """How many devices wait for the line now."""
        return sum(1 for *_, f in self._waiting if not f.done())

    @asynccontextmanager
    async def turn(self, deadline: float) -> AsyncIterator[None]:
        """Hold the line for one request; waiters are served by `deadline` (monotonic seconds), ties in order."""
        if self._busy or self._waiting:
            waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            heapq.heappush(self._waiting, (deadline, next(self._order), waiter))
            try:
                await waiter
            except asyncio.CancelledError:
                if waiter.done() and not waiter.cancelled():
                    self._release()  # granted just as we were cancelled: pass it on
                raise
        else:
            self._busy = True
        self.grants += 1
        try:
            yield
        finally:
            self._release()

    def _release(self) -> None:
        while self._waiting:
            _, _, waiter = heapq.heappop(self._waiting)
            if not waiter.done():
                waiter.set_result(None)  # stays busy: ownership passes straight to the next
                return
        self._busy = False
