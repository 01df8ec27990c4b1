"""A sub-millisecond one-shot timer for the event loop: a Linux timerfd watched with `add_reader`.

asyncio's own timers wake in whole milliseconds (the selector's timeout is rounded up), so waiting out a
1.75 ms inter-frame silence that way adds a quarter to a whole millisecond to every RS-485 transaction. A
timerfd expires at its nanosecond deadline and wakes the loop like any other descriptor: no thread, no
busy polling. Where there is no timerfd (not Linux), the loop's own timer is used.

Deadlines are in `loop.time()` seconds, which is CLOCK_MONOTONIC, the clock the timerfd is armed on.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import os
from typing import Any

_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> Any:
    """The C library's timerfd calls, or None where it has none."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        create, settime = libc.timerfd_create, libc.timerfd_settime
    except (OSError, AttributeError):
        return None
    create.argtypes, create.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
    settime.restype = ctypes.c_int
    return libc


class FineTimer:
    """Sleeps until a deadline with microsecond accuracy; one sleeper at a time (its owner's lock ensures it).

    `open()` creates the timerfd and registers it with the running loop; `close()` undoes both.
    """

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._libc: Any = None
        self._fd = -1
        self._waiter: asyncio.Future[None] | None = None
        self._deadline = 0.0

    @property
    def precise(self) -> bool:
        """Whether a timerfd is in use (False: the loop's millisecond timers)."""
        return self._fd >= 0

    def open(self) -> None:
        """Create the timerfd on the running loop (a no-op when open; falls back silently where unavailable)."""
        if self._loop is not None:
            return
        self._loop = asyncio.get_running_loop()
        self._libc = _libc()
        if self._libc is None:
            return
        fd = int(self._libc.timerfd_create(_CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC))
        if fd < 0:
            return
        self._fd = fd
        self._loop.add_reader(fd, self._expired)

    def close(self) -> None:
        """Unregister and close the timerfd; a sleeper still waiting is woken at once."""
        if self._fd >= 0 and self._loop is not None:
            self._loop.remove_reader(self._fd)
            os.close(self._fd)
        self._fd = -1
        self._loop = None
        self._wake()

    async def sleep_until(self, when: float) -> None:
        """Return at `when` (loop time), or at once if it has passed."""
        if self._loop is None:
            self.open()
        assert self._loop is not None
        delay = when - self._loop.time()
        if delay <= 0:
            return
        if self._fd < 0:
            await asyncio.sleep(delay)
            return
        if self._waiter is not None:
            raise RuntimeError("FineTimer has one sleeper at a time")
        self._deadline = when
        self._arm(when)
        self._waiter = self._loop.create_future()
        try:
            await self._waiter
        finally:
            self._waiter = None
            if self._fd >= 0:
                self._arm(0.0)  # disarmed (also when the sleeper was cancelled)

    def _arm(self, when: float) -> None:
        ns = max(0, int(when * 1e9))
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(ns // 1_000_000_000, ns % 1_000_000_000))
        if self._libc.timerfd_settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def _expired(self) -> None:
        with contextlib.suppress(BlockingIOError):
            os.read(self._fd, 8)  # the expiry count; reading it clears the readiness
        # An expiry left over from a cancelled sleep must not end the next one early.
        if self._loop is not None and self._loop.time() >= self._deadline:
            self._wake()

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)
