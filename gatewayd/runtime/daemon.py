"""`gatewayd`: load the map, run the Gateway, speak to systemd, handle SIGTERM/SIGHUP, serve the control socket."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import time
from typing import TYPE_CHECKING, Any

import structlog

from gatewayd import logs
from gatewayd.config import validate
from gatewayd.defaults import DEFAULT_CONFIG, EX_CONFIG, config_path
from gatewayd.errors import Problem
from gatewayd.model import Config
from gatewayd.runtime.control import ControlServer
from gatewayd.runtime.gateway import Gateway
from gatewayd.runtime.notify import Notifier

if TYPE_CHECKING:
    from gatewayd.zenoh.publisher import ZenohPublisher

STALL_LIMIT = 2.0  # seconds the loop may lag before the watchdog stops being fed

log = structlog.get_logger()


def report(problems: list[Problem]) -> bool:
    """Print problems to stderr; True if any is an error."""
    for p in problems:
        print(p, file=sys.stderr)
    return any(not p.warning for p in problems)


class Daemon:
    """The running process: one Gateway, its control socket, the systemd conversation, the signals."""

    def __init__(self, config: Config, path: str, control_socket: str | None = None) -> None:
        self.path = path
        self.zenoh = self._zenoh(config)
        self.gateway = Gateway(config, observer=self.zenoh.observe if self.zenoh is not None else None)
        self._socket = control_socket or config.gateway.control_socket
        self._notify = Notifier()
        self._stop = asyncio.Event()
        self._lag = 0.0
        self._reloading: asyncio.Task[None] | None = None
        self._control: ControlServer | None = None

    def _zenoh(self, config: Config) -> ZenohPublisher | None:
        if config.zenoh is None:
            return None
        from gatewayd.zenoh.publisher import ZenohPublisher  # zenoh is imported only by maps that enable it

        return ZenohPublisher(config, status=self.status)

    def status(self) -> dict[str, Any]:
        """What `gatewayctl status` shows (also answered over zenoh for `--remote`)."""
        status = self.gateway.status()
        if self.zenoh is not None:
            status["zenoh"] = self.zenoh.status()
        return status

    async def run(self) -> int:
        """Start, serve until SIGTERM/SIGINT, stop with safe values; the exit status."""
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGTERM, self._stop.set)
        loop.add_signal_handler(signal.SIGINT, self._stop.set)
        loop.add_signal_handler(signal.SIGHUP, self._on_hup)
        if self.zenoh is not None:
            await self.zenoh.start()  # opens its session on its own thread: a missing router delays nothing
        await self.gateway.start()
        await self._start_control()
        for name, error in self.gateway.failed_segments():
            log.error("segment unavailable", segment=name, error=error)
        self._notify.send(READY="1", STATUS=self.gateway.summary())
        log.info("gatewayd ready", map=self.path, devices=len(self.gateway.config.devices),
                 control_socket=self._socket, pid=os.getpid())
        health = asyncio.create_task(self._health(), name="health")
        await self._stop.wait()
        log.info("stopping")
        self._notify.send(STOPPING="1", STATUS="stopping: writing safe values")
        health.cancel()
        if self._reloading is not None:
            await asyncio.gather(self._reloading, return_exceptions=True)
        await self.gateway.stop()
        if self.zenoh is not None:
            await self.zenoh.stop()  # after the safe stop: ROS sees the node leave at once
        if self._control is not None:
            await self._control.close()
        self._notify.close()
        log.info("stopped")
        return 0

    async def _start_control(self) -> None:
        shm = self.gateway.config.gateway.shm
        server = ControlServer(self._socket, self._handle, mode=shm.mode, group=shm.group)
        try:
            await server.start()
        except (OSError, KeyError) as exc:
            log.error("control socket unavailable; gatewayctl status will not work, dump still does",
                      path=self._socket, error=str(exc))
            return
        self._control = server

    def _handle(self, request: dict[str, Any]) -> dict[str, Any]:
        cmd = request.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": self.status(), "pid": os.getpid(), "loop_lag_ms":
                    round(self._lag * 1000, 2)}
        if cmd == "ping":
            return {"ok": True}
        return {"ok": False, "error": f"unknown command {cmd!r}"}

    def _on_hup(self) -> None:
        if self._reloading is None or self._reloading.done():
            self._reloading = asyncio.create_task(self._reload(), name="reload")

    async def _reload(self) -> None:
        """Parse off the loop (pure work), refuse a bad map and keep the old one, else swap what changed."""
        self._notify.send(RELOADING="1", MONOTONIC_USEC=str(time.monotonic_ns() // 1000))
        config, problems = await asyncio.to_thread(validate, self.path)
        if config is None:
            log.error("reload refused: the new map is invalid; the old one keeps running",
                      problems=[str(p) for p in problems if not p.warning])
        else:
            await self.gateway.reload(config)
            if self.zenoh is not None:
                await self.zenoh.reload(config)
            elif config.zenoh is not None:
                log.warning("the map's new zenoh: section takes effect at the next restart")
        self._notify.send(READY="1", STATUS=self.gateway.summary())

    async def _health(self) -> None:
        """Measure loop lag; feed the watchdog only while every device task is alive and the loop is not stalled."""
        interval = self._notify.watchdog_interval()
        tick = min(interval, 1.0) if interval else 1.0
        loop = asyncio.get_running_loop()
        last_status = ""
        while True:
            before = loop.time()
            await asyncio.sleep(tick)
            self._lag = max(0.0, loop.time() - before - tick)
            if interval and self._lag < STALL_LIMIT and self.gateway.alive():
                self._notify.send(WATCHDOG="1")
            summary = self.gateway.summary()
            if summary != last_status:
                self._notify.send(STATUS=summary)
                last_status = summary


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line of `gatewayd`."""
    parser = argparse.ArgumentParser(prog="gatewayd", description="Fieldbus gateway daemon (ROBIN segments).")
    parser.add_argument("--config", "-c", help=f"device map (default $GATEWAYD_CONFIG or {DEFAULT_CONFIG})")
    parser.add_argument("--control-socket", help="override gateway.control_socket")
    parser.add_argument("--log", choices=["auto", "json", "console"], default="auto")
    parser.add_argument("--check", action="store_true", help="validate the map and exit")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `gatewayd` command; returns the exit status (78 for an invalid map)."""
    args = parse_args(argv)
    logs.configure(json=None if args.log == "auto" else args.log == "json")
    path = config_path(args.config)
    config, problems = validate(path)
    if report(problems) or config is None:
        print(f"gatewayd: {path}: invalid map, not starting", file=sys.stderr)
        return EX_CONFIG
    if args.check:
        return 0
    return asyncio.run(Daemon(config, path, args.control_socket).run())


if __name__ == "__main__":
    sys.exit(main())
