"""`gatewayd`: load the map, run the Gateway, speak to systemd, handle SIGTERM/SIGHUP, serve the control socket
(status, ping, and captures of a bus streamed to gatewayctl) and, when the map asks, the metrics endpoint."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import signal
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import structlog

from gatewayd import logs
from gatewayd.config import validate
from gatewayd.defaults import DEFAULT_CONFIG, EX_CONFIG, config_path
from gatewayd.errors import Problem
from gatewayd.model import Config, MetricsSettings
from gatewayd.ratelog import RateLimitedLog
from gatewayd.runtime.capture import Captures
from gatewayd.runtime.control import MAX_CLIENTS, ControlServer, Stream
from gatewayd.runtime.gateway import Gateway
from gatewayd.runtime.notify import Notifier

if TYPE_CHECKING:
    from gatewayd.runtime.metrics import MetricsServer
    from gatewayd.zenoh.publisher import ZenohPublisher

STALL_LIMIT = 2.0  # seconds the loop may lag before the watchdog stops being fed
STATUS_MAX_AGE = 0.2  # seconds a status snapshot is served for: many pollers cost one build per interval
FD_RESERVE = 128  # descriptors kept free beyond the control socket's share: segments, reconnects, reloads
EX_USAGE = 64  # sysexits.h EX_USAGE: the command line asks for what this installation cannot do (--loop uvloop)
LOOPS = ("auto", "asyncio", "uvloop")

log = structlog.get_logger()


def report(problems: list[Problem], *, as_json: bool = False) -> bool:
    """Print problems to stderr, or with `as_json` (`--log json`: a log read by machines) log each as one
    `map problem` event with its location; True if any is an error."""
    for p in problems:
        if as_json:
            emit = log.warning if p.warning else log.error
            emit("map problem", file=p.file, line=p.line, column=p.column, path=p.path, via=p.via,
                 message=p.message, hint=p.hint, text=str(p))
        else:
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
        self._metrics: MetricsServer | None = None
        self._snapshot: tuple[float, bytes] | None = None  # (monotonic time built, encoded status reply)
        self._limited = RateLimitedLog(log, 10.0)
        # The Gateway's links by bus name: read from its own dict (it has no public accessor yet).
        self._captures = Captures(lambda: self.gateway.links, lambda: self.gateway.config)
        self.loop: dict[str, str] = {}  # {"loop": "uvloop"|"asyncio", "loop_version": ...}, set by run()

    def _zenoh(self, config: Config) -> ZenohPublisher | None:
        if config.zenoh is None:
            return None
        from gatewayd.zenoh.publisher import ZenohPublisher  # zenoh is imported only by maps that enable it

        return ZenohPublisher(config, status=self.status)

    def status(self) -> dict[str, Any]:
        """What `gatewayctl status` shows (also answered over zenoh for `--remote`)."""
        status = self.gateway.status()
        status.update(self.loop)
        if self.zenoh is not None:
            status["zenoh"] = self.zenoh.status()
        if self._control is not None:
            status["control"] = self._control.status()
        if self._metrics is not None:
            status["metrics"] = self._metrics.status()
        status["captures"] = self._captures.status()
        return status

    def _metrics_status(self) -> dict[str, Any]:
        """What the metrics are built from: the status, with the loop's lag."""
        return {**self.status(), "loop_lag_s": self._lag}

    def _status_reply(self) -> bytes:
        """The encoded status reply, rebuilt at most every STATUS_MAX_AGE (building it walks every device)."""
        now = time.monotonic()
        if self._snapshot is None or now - self._snapshot[0] >= STATUS_MAX_AGE:
            reply = {"ok": True, "status": self.status(), "pid": os.getpid(),
                     "loop_lag_ms": round(self._lag * 1000, 2)}
            self._snapshot = (now, json.dumps(reply).encode())
        return self._snapshot[1]

    async def run(self) -> int:
        """Start, serve until SIGTERM/SIGINT, stop with safe values; the exit status."""
        loop = asyncio.get_running_loop()
        self.loop = loop_info(loop)
        loop.add_signal_handler(signal.SIGTERM, self._stop.set)
        loop.add_signal_handler(signal.SIGINT, self._stop.set)
        loop.add_signal_handler(signal.SIGHUP, self._on_hup)
        loop.set_exception_handler(self._loop_error)
        if self.zenoh is not None:
            await self.zenoh.start()  # opens its session on its own thread: a missing router delays nothing
        await self.gateway.start()
        await self._start_control()
        await self._start_metrics(self.gateway.config.metrics)
        for name, error in self.gateway.failed_segments():
            log.error("segment unavailable", segment=name, error=error)
        self._notify.send(READY="1", STATUS=self.gateway.summary())
        log.info("gatewayd ready", map=self.path, devices=len(self.gateway.config.devices),
                 control_socket=self._socket, pid=os.getpid(), **self.loop)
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
        await self._stop_metrics()
        self._notify.close()
        log.info("stopped")
        return 0

    def _loop_error(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        """asyncio's errors (an accept that fails at the descriptor limit, a task's lost exception): one JSON
        event per kind every 10 s, where the default handler writes a traceback to stderr every time."""
        message = str(context.get("message", "unhandled error in the event loop"))
        exc = context.get("exception")
        # The key is the kind, not the text: asyncio's message embeds object addresses (a callback's repr), which
        # would make every occurrence a new key and the limit nothing.
        where = exc.__traceback__ if isinstance(exc, BaseException) else None
        while where is not None and where.tb_next is not None:
            where = where.tb_next
        origin = f"{where.tb_frame.f_code.co_filename}:{where.tb_lineno}" if where is not None else message[:40]
        self._limited.error("event loop error", key=("loop", type(exc).__name__, origin), message=message,
                            exc_info=exc if isinstance(exc, BaseException) else None)

    async def _start_control(self) -> None:
        shm = self.gateway.config.gateway.shm
        server = ControlServer(self._socket, self._handle, mode=shm.mode, group=shm.group,
                               max_clients=control_clients())
        try:
            await server.start()
        except (OSError, KeyError) as exc:
            log.error("control socket unavailable; gatewayctl status will not work, dump still does",
                      path=self._socket, error=str(exc))
            return
        self._control = server

    async def _start_metrics(self, settings: MetricsSettings | None) -> None:
        """Serve the metrics the map asks for; a port that cannot be bound is logged, the daemon runs on."""
        if settings is None:
            return
        from gatewayd.runtime.metrics import MetricsServer, registry_of  # prometheus_client only when asked

        server = MetricsServer(settings, registry_of(self._metrics_status))
        try:
            await server.start()
        except OSError as exc:
            log.error("metrics endpoint unavailable; running without metrics", listen=settings.listen,
                      error=str(exc))
            return
        self._metrics = server
        log.info("metrics endpoint listening", listen=settings.listen)

    async def _stop_metrics(self) -> None:
        server, self._metrics = self._metrics, None
        if server is not None:
            await server.close()

    def _handle(self, request: dict[str, Any]) -> dict[str, Any] | bytes | Stream:
        cmd = request.get("cmd")
        if cmd == "status":
            return self._status_reply()
        if cmd == "ping":
            return {"ok": True}
        if cmd == "capture":
            return self._captures.start(request)
        return {"ok": False, "error": f"unknown command {cmd!r}"}

    def _on_hup(self) -> None:
        if self._reloading is None or self._reloading.done():
            self._reloading = asyncio.create_task(self._reload(), name="reload")

    async def _reload(self) -> None:
        """Parse off the loop (pure work), refuse a bad map and keep the old one, else swap what changed.

        Whatever happens, systemd hears READY=1 afterwards: a reload that never ends leaves the unit
        "reloading" and the next `systemctl reload` hanging.
        """
        self._notify.send(RELOADING="1", MONOTONIC_USEC=str(time.monotonic_ns() // 1000))
        status: str | None = None
        try:
            status = await self._reload_map()
        # The reload task is a boundary like a device task: the old graph runs on whatever the new map did.
        except Exception as exc:
            log.error("reload failed; the old map runs on", map=self.path, error=repr(exc), exc_info=exc)
            status = f"reload failed: {type(exc).__name__}; the old map runs on"
        finally:
            self._snapshot = None  # the next status shows the new graph, not one from before the reload
            self._notify.send(READY="1", STATUS=status or self.gateway.summary())

    async def _reload_map(self) -> str | None:
        """The reload itself; a STATUS= line when the map was refused, None when it was swapped in."""
        # validate() never raises (an unexpected error inside it is one located problem); _reload's handler
        # covers the swap itself.
        config, problems = await asyncio.to_thread(validate, self.path)
        errors = [str(p) for p in problems if not p.warning]
        if config is None:
            errors = errors or [f"{self.path}: invalid map"]
            log.error("reload refused", map=self.path, errors=len(errors), problems=errors)
            return f"reload refused: {len(errors)} error(s) in {self.path}; the old map runs on"
        await self.gateway.reload(config)
        self._snapshot = None  # status shows the new graph at once (zenoh's reload below may take a while)
        await self._reload_metrics(config.metrics)
        if self.zenoh is not None:
            await self.zenoh.reload(config)
        elif config.zenoh is not None:
            log.warning("the map's new zenoh: section takes effect at the next restart")
        return None

    async def _reload_metrics(self, settings: MetricsSettings | None) -> None:
        """Listen where the new map says: stopped, started, or moved (also retried after a failed bind)."""
        if self._metrics is not None and self._metrics.settings == settings:
            return
        await self._stop_metrics()
        await self._start_metrics(settings)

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


def raise_fd_limit() -> int:
    """Raise the soft RLIMIT_NOFILE to the hard one (systemd's default soft limit is 1,024); the soft limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or soft < hard:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 65536)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError) as exc:
            log.warning("could not raise the descriptor limit", soft=soft, hard=hard, error=str(exc))
    return soft


def _open_fds() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 0  # no /proc: count nothing, the reserve still applies


def control_clients() -> int:
    """How many control clients fit beside a reserve of descriptors for segments and reconnects.

    The control socket holds at most max_clients + 2 descriptors (its listening socket and one connection
    waiting for a slot); what is left above the descriptors open now and FD_RESERVE bounds max_clients
    (MAX_CLIENTS at most, 1 at least), so no client can bring the daemon to EMFILE, where a segment that must
    be re-created cannot be.
    """
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    free = soft - _open_fds() - FD_RESERVE - 2
    clients = max(1, min(MAX_CLIENTS, free))
    if clients < MAX_CLIENTS:
        log.warning("few descriptors: the control socket serves fewer clients at once", limit=soft,
                    clients=clients, wanted=MAX_CLIENTS)
    return clients


def parser() -> argparse.ArgumentParser:
    """The command line of `gatewayd` (also what its man page is made from: tools/manpages.py)."""
    parser = argparse.ArgumentParser(prog="gatewayd", description="Fieldbus gateway daemon (ROBIN segments).")
    parser.add_argument("--config", "-c", help=f"device map (default $GATEWAYD_CONFIG or {DEFAULT_CONFIG})")
    parser.add_argument("--control-socket", help="override gateway.control_socket")
    parser.add_argument("--log", choices=["auto", "json", "console"], default="auto")
    parser.add_argument("--check", action="store_true", help="validate the map and exit")
    parser.add_argument("--loop", choices=LOOPS, default="auto",
                        help="event loop: uvloop when installed (auto, the default), or the one named")
    return parser


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line of `gatewayd`, parsed."""
    return parser().parse_args(argv)


class LoopUnavailable(Exception):
    """`--loop uvloop` where uvloop cannot be imported."""


LoopFactory = Callable[[], asyncio.AbstractEventLoop]


def loop_factory(choice: str) -> LoopFactory | None:
    """The event loop factory for `--loop` (None: asyncio's own loop); LoopUnavailable for a missing uvloop.

    auto takes uvloop when it imports, whatever the reason it does not (absent, or built for another Python).

    uvloop's own `time()` is libuv's clock: whole milliseconds, truncated, so up to 1 ms behind CLOCK_MONOTONIC
    (and CLOCK_MONOTONIC_COARSE on kernels whose tick is 1 ms or finer). gatewayd takes `loop.time()` to be
    CLOCK_MONOTONIC in full: the RTU master stamps frames with it and FineTimer arms a timerfd on that clock at
    such a deadline, then checks `loop.time() >= deadline` on expiry — with uvloop's clock that check fails for
    up to a millisecond after the timerfd fired, the one-shot timer is never re-armed and the RS-485 line hangs
    (tests/test_rtu_daemon.py stalls). So the loop gatewayd runs is uvloop's with asyncio's clock,
    `time.monotonic()`; uvloop's timers still fire on its millisecond clock (call_later rounds the delay to a
    millisecond), which only makes a timer up to ~1.5 ms early or late, as asyncio's may be late.
    """
    if choice == "asyncio":
        return None
    try:
        import uvloop
    except ImportError as exc:
        if choice == "uvloop":
            raise LoopUnavailable(f"uvloop cannot be imported ({exc}); install it (pip install uvloop, or "
                                  f"Debian's python3-uvloop) or run with --loop asyncio or auto") from exc
        return None

    class MonotonicUVLoop(uvloop.Loop):
        """uvloop with asyncio's clock (see above); call_at and asyncio.timeout_at go through time()."""

        def time(self) -> float:
            return time.monotonic()

    return MonotonicUVLoop


def loop_info(loop: asyncio.AbstractEventLoop) -> dict[str, str]:
    """Which event loop runs the daemon, with its version (Python's for asyncio): the status and ready event."""
    uvloop = sys.modules.get("uvloop")
    if uvloop is not None and isinstance(loop, uvloop.Loop):
        return {"loop": "uvloop", "loop_version": str(getattr(uvloop, "__version__", "?"))}
    return {"loop": "asyncio", "loop_version": sys.version.split()[0]}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `gatewayd` command; returns the exit status (78 for an invalid map, 64 for a
    `--loop uvloop` that cannot be had)."""
    args = parse_args(argv)
    logs.configure(json=None if args.log == "auto" else args.log == "json")
    try:
        factory = loop_factory(args.loop)
    except LoopUnavailable as exc:
        print(f"gatewayd: --loop uvloop: {exc}", file=sys.stderr)
        return EX_USAGE
    path = config_path(args.config)
    config, problems = validate(path)
    as_json = args.log == "json"
    if report(problems, as_json=as_json) or config is None:
        if as_json:
            log.error("invalid map, not starting", map=str(path), errors=sum(1 for p in problems if not p.warning))
        else:
            print(f"gatewayd: {path}: invalid map, not starting", file=sys.stderr)
        return EX_CONFIG
    if args.check:
        return 0
    raise_fd_limit()
    with asyncio.Runner(loop_factory=factory) as runner:
        return runner.run(Daemon(config, path, args.control_socket).run())


if __name__ == "__main__":
    sys.exit(main())
