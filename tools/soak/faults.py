"""The faults a soak can inject on its own, on loopback, and what each must leave standing.

- reload (SIGHUP with the same map): the log says `map reloaded` with every device kept, no bus connected
  again, and no to_ros segment dropped quality or aged past its stale_after meanwhile;
- status_burst (200 control-socket `status` requests at once): all 200 answered, and no to_ros segment dropped
  quality or aged past its stale_after meanwhile;
- unlink (one to_ros segment's data, sidecar and semaphore removed): all three back within 3 s, its
  `recreations` counter up by one, new samples read after it, no quality drop;
- chmod (a to_ros data object set to mode 000): the map's mode back within 3 s, its `modes_restored` counter up.
In every case a to_ros `seq` that went backwards (or another daemon pid) meanwhile means it did not hold.

Each runs in a window of the reader (watch.Window) so what the reader saw meanwhile is attributed to it.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import stat
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from gatewayd.ctl.control_client import request
from gatewayd.shm import client
from gatewayd.shm import meta as sidecar
from gatewayd.shm.sem import sem_path, shm_path
from tools.soak.procs import Stack
from tools.soak.watch import Watcher

KINDS = ("reload", "status_burst", "unlink", "chmod")
BURST = 200
SETTLE = 2.0  # s the reader keeps watching after a fault's own checks, before its window closes
LAST = 8.0  # s before the end of the run when no fault starts any more (one takes up to ~3 waits + SETTLE)
BACK_WITHIN = 3.0  # s a re-created object or a restored mode may take (the daemon checks once per poll period)


@dataclass
class Outcome:
    """One fault tried: when (s into the soak), on what, whether it held, and the figures behind the verdict."""

    kind: str
    at_s: float
    target: str | None
    held: bool
    detail: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "at_s": round(self.at_s, 1), "target": self.target, "held": self.held,
                **self.detail}


async def _status(stack: Stack) -> dict[str, Any]:
    reply = await request(stack.socket, "status", timeout=5.0)
    status: dict[str, Any] = reply["status"]
    return status


def _segment(status: dict[str, Any], name: str) -> dict[str, Any]:
    for device in status["devices"].values():
        if name in device["segments"]:
            entry: dict[str, Any] = device["segments"][name]
            return entry
    raise KeyError(name)


async def _within(cond: Callable[[], Awaitable[bool]], timeout: float) -> float | None:
    """Seconds until `cond()` held, polled every 10 ms; None if it did not within `timeout`."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if await cond():
            return time.monotonic() - start
        await asyncio.sleep(0.01)
    return None


class Faults:
    """Tries the faults in turn, one every `every` s; `outcomes` lists them."""

    def __init__(self, stack: Stack, watcher: Watcher, started: float) -> None:
        self.stack = stack
        self.watcher = watcher
        self.started = started
        self.outcomes: list[Outcome] = []
        self._targets = list(watcher.segments)
        self._turn = 0

    async def run(self, stop: asyncio.Event, every: float, first: float, end: float) -> None:
        """Inject until `stop`: the first after `first` s, then one per `every` s, kinds in rotation; none that
        would start within LAST s of the monotonic time `end` (it could not finish inside the run). every 0: none."""
        if every <= 0:
            return
        delay = first
        while True:
            try:
                await asyncio.wait_for(stop.wait(), delay)
                return
            except TimeoutError:
                pass
            begun = time.monotonic()
            if end - begun < LAST:
                return
            await self.one(KINDS[self._turn % len(KINDS)])
            self._turn += 1
            delay = max(0.0, every - (time.monotonic() - begun))

    async def one(self, kind: str) -> Outcome:
        """Inject one fault of `kind` and judge it."""
        at = time.monotonic() - self.started
        target = self._targets[(self._turn // len(KINDS)) % len(self._targets)] if kind in ("unlink", "chmod") else None
        window = self.watcher.open()
        try:
            if kind == "reload":
                held, detail = await self._reload()
            elif kind == "status_burst":
                held, detail = await self._burst()
            elif kind == "unlink":
                assert target is not None
                held, detail = await self._unlink(target)
            else:
                assert target is not None
                held, detail = await self._chmod(target)
            await asyncio.sleep(SETTLE)  # the reader keeps reading: what it sees now still counts for this fault
        except Exception as exc:
            held, detail = False, {"error": repr(exc)}
        finally:
            self.watcher.close(window)
        worst = window.worst(self.watcher.stale_after)
        detail["reader_max_age_s"] = {n: round(a, 3) for n, a in sorted(window.max_age.items())}
        detail["reader_quality_drops"] = dict(window.drops)
        detail["seq_faults"] = window.faults
        if window.faults:
            held = False
        if kind in ("reload", "status_burst"):
            detail["aged_or_dropped"] = worst
            held = held and not worst
        elif kind == "unlink" and window.drops:
            held = False
        outcome = Outcome(kind, at, target, held, detail)
        self.outcomes.append(outcome)
        return outcome

    async def _reload(self) -> tuple[bool, dict[str, Any]]:
        before = await _status(self.stack)
        offset = self.stack.log.stat().st_size
        os.kill(self.stack.daemon.pid, signal.SIGHUP)
        event: dict[str, Any] | None = None

        async def logged() -> bool:
            nonlocal event
            event = _reload_event(self.stack.log.read_bytes()[offset:])
            return event is not None

        took = await _within(logged, 10.0)
        await asyncio.sleep(0.5)  # a reconnect, if the reload caused one, shows in the counters by then
        after = await _status(self.stack)
        devices = sorted(before["devices"])
        reconnected = sorted(n for n, b in before["buses"].items()
                             if after["buses"].get(n, {}).get("connects") != b["connects"])
        kept = sorted(event.get("kept", [])) if event else []
        held = event is not None and event.get("event") == "map reloaded" and kept == devices and not reconnected
        return held, {"reload_s": None if took is None else round(took, 3), "log_event": event and event.get("event"),
                      "kept": kept, "not_kept": sorted(set(devices) - set(kept)), "buses_reconnected": reconnected}

    async def _burst(self) -> tuple[bool, dict[str, Any]]:
        start = time.monotonic()
        replies = await asyncio.gather(*(request(self.stack.socket, "status", timeout=10.0) for _ in range(BURST)),
                                       return_exceptions=True)
        took = time.monotonic() - start
        ok = sum(1 for r in replies if isinstance(r, dict) and "status" in r)
        errors = sorted({type(r).__name__ for r in replies if isinstance(r, BaseException)})
        return ok == BURST, {"requests": BURST, "answered": ok, "errors": errors, "took_s": round(took, 3)}

    async def _unlink(self, name: str) -> tuple[bool, dict[str, Any]]:
        before = _segment(await _status(self.stack), name)["recreations"]
        samples = self.watcher.segments[name].samples
        removed = client.unlink(name)
        paths = [shm_path(name), shm_path(sidecar.name_of(name)), sem_path(name)]

        async def back() -> bool:
            return all(p.exists() for p in paths)

        async def counted() -> bool:
            return bool(_segment(await _status(self.stack), name)["recreations"] > before)

        async def reading() -> bool:
            return self.watcher.segments[name].samples > samples + 1

        took = await _within(back, BACK_WITHIN)
        count = await _within(counted, BACK_WITHIN)
        fresh = await _within(reading, BACK_WITHIN)
        held = removed == 3 and took is not None and count is not None and fresh is not None
        return held, {"removed": removed, "recreated_s": None if took is None else round(took, 3),
                      "counted": count is not None, "read_again": fresh is not None}

    async def _chmod(self, name: str) -> tuple[bool, dict[str, Any]]:
        data = shm_path(name)
        mode = self.stack.config.gateway.shm.mode
        before = _segment(await _status(self.stack), name)["modes_restored"]
        os.chmod(data, 0)

        async def restored() -> bool:
            return stat.S_IMODE(data.stat().st_mode) == mode

        async def counted() -> bool:
            return bool(_segment(await _status(self.stack), name)["modes_restored"] > before)

        took = await _within(restored, BACK_WITHIN)
        if took is None:
            os.chmod(data, mode)  # the daemon did not: put it back so the soak can go on
        count = await _within(counted, BACK_WITHIN)
        return took is not None and count is not None, {
            "restored_s": None if took is None else round(took, 3), "counted": count is not None}


def _reload_event(log: bytes) -> dict[str, Any] | None:
    """The first reload outcome (`map reloaded`, `reload refused`, `reload failed...`) in a JSON log chunk."""
    for line in log.splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and str(entry.get("event", "")).startswith(("map reloaded", "reload ")):
            return entry
    return None
