"""The ROBIN named semaphore as a mutex: open or create, take without blocking, repair dead holders and over-posts.

robin_bridge creates the semaphore with initial value 1 and brackets every copy with `sem_wait` / `sem_post`.
Two faults follow from that protocol, and both are repaired here:

- a holder that dies between wait and post leaves the value at 0 forever: after `timeout` of finding it taken,
  the holder is presumed dead and the semaphore is posted once;
- a holder presumed dead that was only slow posts later, leaving the value at 2 (two peers may then enter at
  once): whenever the value is above 0 while we hold it, the extra posts are taken back, so it returns to 1.

Nothing here blocks the calling thread except `take_blocking`, which is for command-line peers.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import posix_ipc

# glibc keeps POSIX shm objects and named semaphores as files here (the semaphore as "sem.<name>").
SHM_DIR = Path("/dev/shm")


def shm_path(name: str) -> Path:
    """The file behind the shm object `name`."""
    return SHM_DIR / name


def sem_path(name: str) -> Path:
    """The file behind the named semaphore `name`."""
    return SHM_DIR / f"sem.{name}"


def open_semaphore(name: str, mode: int, *, create: bool = True) -> tuple[posix_ipc.Semaphore, bool]:
    """Open the semaphore `name`, creating it with value 1 if `create` and it is missing; (semaphore, created).

    Raises posix_ipc.ExistentialError (missing and not `create`) or posix_ipc.PermissionsError. An existing
    semaphore is opened without O_CREAT, which fs.protected_regular never refuses.
    """
    for _ in range(8):  # a peer may unlink between our two attempts; try again
        if create:
            try:
                return posix_ipc.Semaphore("/" + name, posix_ipc.O_CREX, mode, 1), True
            except posix_ipc.ExistentialError:
                pass
        try:
            return posix_ipc.Semaphore("/" + name, 0), False
        except posix_ipc.ExistentialError:
            if not create:
                raise
    raise posix_ipc.ExistentialError(f"semaphore {name} keeps appearing and vanishing")


@dataclass(frozen=True, slots=True)
class Held:
    """A semaphore we now hold, and what it took to get it."""

    sem: posix_ipc.Semaphore
    overposts: int = 0
    recovered: bool = False
    waited: bool = False

    def release(self) -> None:
        """sem_post: the end of the critical section."""
        self.sem.release()


def try_take(sem: posix_ipc.Semaphore) -> Held | None:
    """Take the semaphore if it is free now (sem_trywait), taking back any over-posts; None if it is not."""
    try:
        sem.acquire(0)
    except posix_ipc.BusyError:
        return None
    return Held(sem, overposts=take_back_overposts(sem))


def take_back_overposts(sem: posix_ipc.Semaphore) -> int:
    """While holding: take back every extra post (the value should be 0 now), so our post leaves it at 1.

    Returns how many were taken back (0 in the normal case).
    """
    taken = 0
    while sem.value > 0:
        try:
            sem.acquire(0)
        except posix_ipc.BusyError:
            break
        taken += 1
    return taken


async def take(current: Callable[[], posix_ipc.Semaphore], timeout: float) -> Held:
    """Take the semaphore without blocking the event loop: retry in short sleeps; post once for a dead holder.

    `current` is called on every try, so a semaphore re-opened meanwhile (after a peer unlinked it) is the one
    taken. After `timeout` of finding it taken, the holder is presumed dead: it is posted once and the wait
    starts over, so a live but slow peer that takes it next gets another full `timeout`.
    """
    loop = asyncio.get_running_loop()
    step = max(0.0002, min(0.001, timeout / 20))
    recovered = False
    started = loop.time()
    while True:
        sem = current()
        held = try_take(sem)
        if held is not None:
            return Held(sem, held.overposts, recovered, waited=True)
        if loop.time() - started >= timeout:
            sem.release()
            recovered = True
            started = loop.time()
            continue
        await asyncio.sleep(step)


def take_blocking(sem: posix_ipc.Semaphore, timeout: float) -> Held | None:
    """Wait up to `timeout` seconds (sem_timedwait, blocking this thread); None if it stayed taken.

    For command-line peers only: a daemon must use `take`.
    """
    held = try_take(sem)
    if held is not None:
        return held
    deadline = time.monotonic() + timeout
    remaining = timeout
    while remaining > 0:
        try:
            sem.acquire(remaining)
        except posix_ipc.BusyError:
            return None
        except posix_ipc.SignalError:
            remaining = deadline - time.monotonic()
            continue
        return Held(sem, overposts=take_back_overposts(sem), waited=True)
    return None
