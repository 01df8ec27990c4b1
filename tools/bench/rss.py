"""Daemon memory: VmRSS of gatewayd running the demo map, after warm-up, vs a bare import of its libraries.

One repetition: the demo's simulators (`python -m tools.sim` on free ports, the CANopen drives and the BMS on
ptys), a copy of etc/gatewayd.yaml with those ports and paths and segment names made unique, gatewayd on it;
once every device has polled for the warm-up and a command went through (as the demo's held setpoint does),
VmRSS is sampled a few times and the last sample kept. Baseline: a process that only imports pymodbus,
structlog, yaml, posix_ipc, serial, can and canopen, the floor any daemon built on these libraries starts from.
PSS (shared pages divided among their users) and the peak (VmHWM) are noted alongside.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import tempfile
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from gatewayd.config import load
from gatewayd.ctl.control_client import request
from gatewayd.model import Config
from gatewayd.shm import client
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import layout_of
from tools.bench.common import REPO, Figure, Stat, child, pss_kb, ratios, read_line, status_kb, suffix, tail, until

TARGET_MB = 60.0
DEMO_MAP = REPO / "etc" / "gatewayd.yaml"
BARE_IMPORT = ("import pymodbus, structlog, yaml, posix_ipc, serial, can, canopen, sys; print('ready', flush=True); "
               "sys.stdin.read()")


@dataclass(frozen=True, slots=True)
class Plan:
    """How long to warm up, how many readings and repetitions."""

    reps: int
    warmup_polls: int  # of the slowest device (the conveyor, 100 ms)
    samples: int  # VmRSS readings 0.2 s apart after the warm-up


FULL = Plan(reps=3, warmup_polls=50, samples=10)
QUICK = Plan(reps=1, warmup_polls=5, samples=2)


def demo_copy(ports: dict[str, int], rtu: str, sfx: str, tmp: Path | None = None) -> str:
    """The demo map as YAML text: TCP buses on the simulators' ports, the RS-485 line on the simulator's pty,
    the CAN bus and the BMS UART on their simulators' ptys in `tmp`, and segment names made unique (`_<sfx>` on
    explicit segments, `<sfx>_` added to a profile's prefix)."""
    data: Any = yaml.safe_load(DEMO_MAP.read_text())
    folder = tmp or Path(rtu).parent
    for name, bus in data["buses"].items():
        if bus["kind"] == "modbus_rtu":
            bus["device"] = rtu
        elif bus["kind"] == "canopen":
            bus["channel"] = str(folder / "can0")
        elif bus["kind"] == "serial":
            bus["device"] = str(folder / "bms")
        elif name == "plc":
            bus["port"] = ports["conveyor"]
        elif name == "arm":
            bus["port"] = ports["hc10"]
    for device in data["devices"].values():
        if "segments" in device:
            device["segments"] = {f"{name}_{sfx}": seg for name, seg in device["segments"].items()}
        elif "protocol" in device:  # the BMS: one segment, named by `segment:`
            device["segment"] = f"{device.get('segment', 'bms_state')}_{sfx}"
        elif device.get("profile") == "diff_drive":
            device["prefix"] = f"{device.get('prefix', 'wheel')}_{sfx}"
        else:
            device["prefix"] = f"{device.get('prefix', '')}{sfx}_"
    return yaml.safe_dump(data, sort_keys=False)


async def start_sims(proc: asyncio.subprocess.Process) -> dict[str, int]:
    """Read `NAME HOST:PORT` lines (and `rtu LINK`) up to `ready` from `python -m tools.sim`."""
    ports: dict[str, int] = {}
    while (line := await read_line(proc, 30.0, "the simulators' addresses")) != "ready":
        name, address = line.split()
        if name != "rtu":
            ports[name] = int(address.rsplit(":", 1)[1])
    return ports


@contextlib.asynccontextmanager
async def demo_sims(tmp: Path, *bms_args: str) -> AsyncIterator[dict[str, int]]:
    """The demo's simulators in `tmp`, as `make demo` runs them (Modbus TCP conveyor and HC10 and the RS-485
    line on `tmp/rs485`, both CANopen drives behind `tmp/can0`, the JBD BMS on `tmp/bms`), each ready; the
    TCP ports by name. Stopped on leaving."""
    async with (
        child("-m", "tools.sim", "--conveyor-port", "0", "--hc10-port", "0", "--rtu", str(tmp / "rs485")) as sims,
        child("-m", "tools.sim.cia402", "--slcan", str(tmp / "can0"), "--nodes", "2,3") as drives,
        child("-m", "tools.sim.bms", "--protocol", "jbd", "--link", str(tmp / "bms"), *bms_args) as bms,
    ):
        ports = await start_sims(sims)
        for proc, what in ((drives, "the drive simulator"), (bms, "the BMS simulator")):
            while await read_line(proc, 30.0, what) != "ready":
                pass
        yield ports


async def command(config: Config, socket: str) -> None:
    """Write the demo's setpoint once (advancing the writer sequence) and wait until the daemon reports it."""
    device = config.device("conveyor")
    segment = next(s for s in device.segments if s.name.startswith("conveyor_cmd"))
    seq = client.write(segment.name, layout_of(segment), {"speed_setpoint": 1.2})

    async def applied() -> bool:
        return client.read_meta(segment.name).applied_seq >= seq

    await until(applied, 10.0, "the daemon to apply the command")


async def measure_daemon(tmp: Path, ports: dict[str, int], plan: Plan) -> tuple[int, int | None, int]:
    """(VmRSS kB, Pss kB, VmHWM kB) of gatewayd on a demo copy after warm-up."""
    sfx = suffix()
    map_path = tmp / f"{sfx}.yaml"
    map_path.write_text(demo_copy(ports, str(tmp / "rs485"), sfx, tmp))
    config = load(map_path)
    socket = str(tmp / f"{sfx}.sock")
    log = open(tmp / f"{sfx}.log", "wb")  # noqa: SIM115 - closed below, after the child is gone
    try:
        args = ("-m", "gatewayd.runtime.daemon", "--config", str(map_path), "--control-socket", socket, "--log", "json")
        async with child(*args, stdout=log) as proc:

            async def warm() -> bool:
                if proc.returncode is not None:
                    raise RuntimeError(f"gatewayd exited {proc.returncode}:\n{tail(log.name)}")
                devices = (await request(socket, "status"))["status"]["devices"]
                return all(d["polls"] >= plan.warmup_polls and d["state"] == "GOOD" for d in devices.values())

            await until(warm, 60.0, "gatewayd to poll the demo devices")
            await command(config, socket)
            rss = 0
            for _ in range(plan.samples):
                await asyncio.sleep(0.2)  # spacing between readings of a running process
                rss = status_kb(proc.pid, "VmRSS")
            return rss, pss_kb(proc.pid), status_kb(proc.pid, "VmHWM")
    finally:
        log.close()
        for _, segment in config.segments():
            unlink(segment.name)


async def measure_bare() -> int:
    """VmRSS kB of a process that only imports the daemon's libraries."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", BARE_IMPORT, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, cwd=REPO
    )
    try:
        await read_line(proc, 30.0, "ready")
        return status_kb(proc.pid, "VmRSS")
    finally:
        assert proc.stdin is not None
        proc.stdin.close()
        await asyncio.wait_for(proc.wait(), 10.0)


async def run(quick: bool) -> list[Figure]:
    """The benchmark: one simulator process, a fresh daemon and a fresh baseline per repetition."""
    plan = QUICK if quick else FULL
    rss: list[float] = []
    pss: list[float] = []
    hwm: list[float] = []
    base: list[float] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-rss-") as tmpdir:
        tmp = Path(tmpdir)
        async with demo_sims(tmp) as ports:
            for _ in range(plan.reps):
                r, p, h = await measure_daemon(tmp, ports, plan)
                rss.append(r / 1024)
                hwm.append(h / 1024)
                if p is not None:
                    pss.append(p / 1024)
                base.append(await measure_bare() / 1024)
    value = Stat.of(rss)
    note = f"peak VmHWM {Stat.of(hwm).median:.1f} MB"
    if pss:
        note += f", PSS {Stat.of(pss).median:.1f} MB"
    return [
        Figure("rss", "gatewayd VmRSS, demo map", "MB", value, Stat.of(base),
               "python -c 'import pymodbus, structlog, yaml, posix_ipc, serial, can, canopen'", ratios(rss, base),
               f"< {TARGET_MB:g} MB", value.median < TARGET_MB, note),
    ]
