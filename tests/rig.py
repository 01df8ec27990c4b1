"""A test rig: a real gatewayd process on a generated map against real Modbus servers on loopback.

    async with Rig(tmp_path, MAP_TEMPLATE, ports={"plc": sim.port}) as rig:
        await rig.until(lambda: rig.dump("conveyor")["segments"][...]["quality"] == "GOOD")

Segment names in the template carry `{sfx}`, replaced by a per-test suffix so tests never share /dev/shm names.
Every daemon the rig starts runs `--loop $GATEWAYD_TEST_LOOP` (default auto: uvloop when installed); `make unit`
runs the daemon-level tests a second time with GATEWAYD_TEST_LOOP=asyncio.
"""

from __future__ import annotations

import asyncio
import inspect
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gatewayd import health
from gatewayd.config import load
from gatewayd.ctl.control_client import request
from gatewayd.shm.client import unlink
from gatewayd.snapshot import device_state

_counter = itertools.count()
REPO = Path(__file__).resolve().parent.parent


def suffix() -> str:
    """Unique per test process and call, so parallel or repeated runs never collide in /dev/shm."""
    return f"{os.getpid()}_{next(_counter)}"


async def until(cond: Callable[[], object], timeout: float = 5.0, what: str = "condition") -> None:
    """Poll `cond` (sync, or returning an awaitable) until it holds; fail after `timeout` seconds.

    This replaces sleeps: it returns as soon as the condition is true, and bounds the wait.
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            result = cond()
            if inspect.isawaitable(result):
                result = await result
            if result:
                return
        except (KeyError, TypeError):
            pass  # the segment or field is not there yet
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.02)


def own_health(text: str, sfx: str) -> str:
    """The map with a health segment of its own (`gatewayd_health_<sfx>`) unless it names one: the default
    `gatewayd_health` would be shared by every daemon of the suite, each with its own map's layout. Added after
    `gateway:` or, without that section, at the end, so the map's other lines keep their numbers below it."""
    lines = text.splitlines(keepends=True)
    if any(line.lstrip().startswith("health:") for line in lines):
        return text
    own = f"  health: {{segment: gatewayd_health_{sfx}}}\n"
    for i, line in enumerate(lines):
        if line.rstrip() == "gateway:":
            return "".join([*lines[: i + 1], own, *lines[i + 1 :]])
    return text + ("" if text.endswith("\n") else "\n") + "gateway:\n" + own


class Rig:
    """Writes the map, starts `gatewayd` as a subprocess, tears everything down (segments included)."""

    def __init__(self, tmp_path: Path, template: str, **subs: Any) -> None:
        self.sfx = suffix()
        self.tmp = tmp_path
        self.map_path = tmp_path / "gatewayd.yaml"
        self.socket = str(tmp_path / "control.sock")
        self.log_path = tmp_path / "gatewayd.log"
        self.write_map(template, **subs)
        self.config = load(self.map_path)
        self.proc: subprocess.Popen[bytes] | None = None

    def write_map(self, template: str, **subs: Any) -> None:
        self.map_path.write_text(own_health(template.format(sfx=self.sfx, **subs), self.sfx))

    def name(self, base: str) -> str:
        return f"{base}_{self.sfx}"

    async def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        loop = os.environ.get("GATEWAYD_TEST_LOOP", "auto")  # gatewayd --loop, read at each start
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(self.map_path),
             "--control-socket", self.socket, "--log", "json", "--loop", loop],
            stdout=self._log, stderr=subprocess.STDOUT, env=env, cwd=REPO,
        )
        await until(self._ready, 15.0, "gatewayd to answer on its control socket")

    def _ready(self) -> bool:
        assert self.proc is not None
        if self.proc.poll() is not None:
            raise AssertionError(f"gatewayd exited {self.proc.returncode}:\n{self.log()}")
        return os.path.exists(self.socket)

    async def status(self) -> dict[str, Any]:
        reply = await request(self.socket, "status")
        status: dict[str, Any] = reply["status"]
        return status

    def dump(self, device: str) -> dict[str, Any]:
        return device_state(self.config.device(device))

    def segment(self, device: str, base: str) -> dict[str, Any]:
        seg: dict[str, Any] = self.dump(device)["segments"][self.name(base)]
        return seg

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out

    def signal(self, sig: signal.Signals) -> None:
        assert self.proc is not None
        self.proc.send_signal(sig)

    async def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM and wait; the exit status."""
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            while self.proc.poll() is None and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
                raise AssertionError(f"gatewayd did not stop on SIGTERM:\n{self.log()}")
        self._log.close()
        return self.proc.returncode

    def clean(self) -> None:
        for _, segment in self.config.segments():
            unlink(segment.name)
        for name in health.segment_names(self.config):
            unlink(name)

    async def __aenter__(self) -> Rig:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            if self.proc is not None and self.proc.poll() is None:
                await self.stop()
        finally:
            self.clean()
