"""The soak's processes: the demo's simulators and one gatewayd, started as tools/demo.sh starts them, stopped
and the map's segments removed (`gatewayctl clean`) on the way out, whatever ends the soak.

By default the map is a copy of etc/gatewayd.yaml with free ports, ptys in the run folder and segment names
made unique (tools/bench/rss.py's `demo_copy`), so a soak never collides with `make demo` or a test in the same
tree. `--map FILE` runs that map as it is (the demo's fixed ports and paths); the simulators are pointed at its
buses by kind, as demo.sh does for etc/gatewayd.yaml.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from gatewayd.config import load
from gatewayd.ctl.control_client import request
from gatewayd.model import CanopenBus, Config, ModbusRtuBus, SerialBus
from gatewayd.shm.sem import shm_path
from tools.bench.common import REPO, python_env, stop, suffix, tail, until
from tools.bench.rss import demo_copy, start_sims

START_TIMEOUT = 60.0  # s for the simulators to listen and every device of the map to be polled GOOD


@dataclass
class Stack:
    """What a soak runs against: the map, the daemon's process, its control socket and log."""

    config: Config
    map_path: Path
    socket: str
    daemon: asyncio.subprocess.Process
    log: Path
    run: Path


async def _spawn(run: Path, name: str, *args: str, env: dict[str, str] | None = None) -> asyncio.subprocess.Process:
    """`python args...` from the repo in its own session (a Ctrl-C at the terminal reaches only the soak, which
    then stops its children in order), stdout and stderr to run/NAME.log unless a pipe is asked for."""
    out: int | IO[bytes] = asyncio.subprocess.PIPE
    if name != "sim":
        out = open(run / f"{name}.log", "wb")  # noqa: SIM115 - the child holds it; closed with the run folder
    return await asyncio.create_subprocess_exec(
        sys.executable, *args, stdout=out, stderr=asyncio.subprocess.STDOUT, stdin=asyncio.subprocess.DEVNULL,
        cwd=REPO, env=env or python_env(), start_new_session=True,
    )


def _paths(config: Config) -> tuple[str | None, str | None, str | None]:
    """(RS-485 pty, slcan pty, BMS UART pty) that the map's buses name, for the simulators to create."""
    rtu = next((b.device for b in config.buses if isinstance(b, ModbusRtuBus)), None)
    can = next((b.channel.split("@")[0] for b in config.buses if isinstance(b, CanopenBus)), None)
    uart = next((b.device for b in config.buses if isinstance(b, SerialBus)), None)
    return rtu, can, uart


def in_use(config: Config) -> list[str]:
    """The map's segments that exist now: another daemon (a demo, another soak) runs this map here."""
    return [s.name for _, s in config.segments() if shm_path(s.name).exists()]


async def _drain(proc: asyncio.subprocess.Process, log: Path) -> None:
    """Copy what the simulators print after `ready` to their log: an unread pipe would block them when full."""
    assert proc.stdout is not None
    with log.open("ab") as out:
        while line := await proc.stdout.readline():
            out.write(line)
            out.flush()


def _clean(map_path: Path) -> None:
    """`gatewayctl clean`: unlink the map's segments (the daemon never does)."""
    subprocess.run([str(REPO / ".venv" / "bin" / "gatewayctl"), "--config", str(map_path), "clean"],
                   cwd=REPO, capture_output=True, timeout=30, check=False)


@contextlib.asynccontextmanager
async def stack(run: Path, map_arg: Path | None, daemon_args: Sequence[str] = ()) -> AsyncIterator[Stack]:
    """The simulators and gatewayd (`daemon_args` added to its command line), up and every device GOOD; on
    leaving, all stopped and the segments gone."""
    procs: list[asyncio.subprocess.Process] = []
    drains: list[asyncio.Task[None]] = []
    map_path = map_arg
    config: Config | None = None
    try:
        if map_arg is None:
            sims = await _spawn(run, "sim", "-m", "tools.sim", "--conveyor-port", "0", "--hc10-port", "0",
                                "--rtu", str(run / "rs485"))
            procs.append(sims)
            ports = await start_sims(sims)
            drains.append(asyncio.create_task(_drain(sims, run / "sim.log")))
            sfx = suffix()
            map_path = run / f"soak_{sfx}.yaml"
            map_path.write_text(demo_copy(ports, str(run / "rs485"), f"soak{sfx}", run))
        assert map_path is not None
        config = load(map_path)
        busy = in_use(config)
        if busy:
            raise RuntimeError(f"the map's segments exist already ({', '.join(busy)}): a daemon runs this map")
        rtu, can, uart = _paths(config)
        if map_arg is not None:
            for link in (rtu, can, uart):
                if link is not None:
                    Path(link).parent.mkdir(parents=True, exist_ok=True)
            sims = await _spawn(run, "sim", "-m", "tools.sim", "--config", str(map_path),
                                *(("--rtu", rtu) if rtu else ()))
            procs.append(sims)
            await start_sims(sims)
            drains.append(asyncio.create_task(_drain(sims, run / "sim.log")))
        if can is not None:
            drives = await _spawn(run, "drives", "-m", "tools.sim.cia402", "--slcan", can, "--nodes", "2,3")
            procs.append(drives)
        if uart is not None:
            bms = await _spawn(run, "bms", "-m", "tools.sim.bms", "--protocol", "jbd", "--link", uart,
                               "--speed", "60")
            procs.append(bms)
        waiter = await _spawn(run, "wait_port", "-m", "tools.wait_port", "--map", str(map_path), "--timeout", "30")
        if await asyncio.wait_for(waiter.wait(), 40) != 0:
            raise RuntimeError(f"the simulators did not come up:\n{tail(run / 'wait_port.log')}")
        socket = str(run / "control.sock")
        env = {**python_env(), "STATE_DIRECTORY": str(run)}
        daemon = await _spawn(run, "gatewayd", "-m", "gatewayd.runtime.daemon", "--config", str(map_path),
                              "--control-socket", socket, "--log", "json", *daemon_args, env=env)
        procs.append(daemon)
        out = Stack(config, map_path, socket, daemon, run / "gatewayd.log", run)
        try:
            await until(lambda: _all_good(out), START_TIMEOUT, "every device of the map GOOD")
        except RuntimeError as exc:
            raise RuntimeError(f"{exc}: {await _not_good(out)}") from None
        yield out
    finally:
        for proc in reversed(procs):  # the daemon first: it writes the safe values while the devices still answer
            with contextlib.suppress(Exception):
                await stop(proc)
        for task in drains:
            task.cancel()
        if map_path is not None:
            _clean(map_path)
        if map_arg is not None and config is not None:
            _rmdir_links(config)


async def _all_good(s: Stack) -> bool:
    if s.daemon.returncode is not None:
        raise RuntimeError(f"gatewayd exited {s.daemon.returncode}:\n{tail(s.log)}")
    devices = (await request(s.socket, "status"))["status"]["devices"]
    return all(d["state"] == "GOOD" for d in devices.values())


async def _not_good(s: Stack) -> str:
    """The devices that are not GOOD, with their state and poll count (why a start timed out)."""
    try:
        devices = (await request(s.socket, "status"))["status"]["devices"]
    except (OSError, KeyError, ValueError, TimeoutError) as exc:
        return f"no status ({exc!r}); gatewayd log:\n{tail(s.log)}"
    return ", ".join(f"{n} {d['state']} after {d['polls']} polls (last error {d['last_error']})"
                     for n, d in devices.items() if d["state"] != "GOOD")


def _rmdir_links(config: Config) -> None:
    """Remove the folders the map's pty links lived in when empty (demo.sh's `rmdir`)."""
    for link in _paths(config):
        if link is not None:
            with contextlib.suppress(OSError):
                os.rmdir(Path(link).parent)
