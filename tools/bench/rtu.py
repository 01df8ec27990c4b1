"""Modbus RTU: the idle time gatewayd adds between a reply and the next request beyond the required silence,
and transactions/s against the wire limit, on a simulated line whose slave paces its bytes at the baud rate.

Per line setting (19200 8E1, 115200 8N1), each repetition with fresh processes:
1. `python -m tools.sim.rtu --paced` serves units 1-3 on a pty in a process of its own: a request counts as
   received its wire time after its bytes arrive, the reply starts one inter-frame silence later and each
   of its bytes leaves at the end of its character time, so the line behaves as a real one would.
2. The master is either the real daemon (`gatewayd` on a map of three devices on that line, units 1-3, poll
   1 ms so one is always due: every transaction goes through the bus's EDF turns, the decode and the shm
   publish), measured over a window after a warm-up; or `ModbusRtuDriver` alone in this process, back to
   back. Each transaction reads 10 holding registers: an 8-byte request, a 25-byte reply.
3. The slave's timeline (when each request arrived, when each reply's last byte left) gives the idle time:
   next request's arrival - previous reply's end - the required silence, i.e. what the master adds beyond
   the spec (the slave's own wake-up latency is in it: an upper bound). The baseline of the rate is the wire
   limit, 1 / ((8 + 25) characters + two silences): request, reply, the master's silence before each request
   and the slave's before each reply (a real slave's processing time would only lower it).
For comparison, pymodbus's AsyncModbusSerialClient drives the same slave at 115200 8N1 (at 8E1 it cannot
open a pty): the silence it keeps before a request against the one the spec requires, and its rate.
Run alone: `python -m tools.bench.rtu [--quick]`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import statistics
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymodbus.client import AsyncModbusSerialClient

from gatewayd.codecs.modbus import ReadRequest
from gatewayd.ctl.control_client import request
from gatewayd.drivers.modbus_rtu import ModbusRtuDriver
from gatewayd.model import ModbusRtuBus, Parity, Table
from gatewayd.shm.client import unlink
from tools.bench.common import Figure, Stat, child, ratios, read_line, suffix, tail, until

UNITS = (1, 2, 3)
REGISTERS = 10
REQUEST_BYTES = 8
REPLY_BYTES = 5 + 2 * REGISTERS
LINES = ((19200, Parity.EVEN), (115200, Parity.NONE))
IDLE_MEDIAN_MS = 0.5
IDLE_P99_MS = 2.0
RATE_TARGET = 0.9


@dataclass(frozen=True, slots=True)
class Plan:
    """How much to measure: repetitions, the daemon's window (s) and warm-up polls, the driver's transactions."""

    reps: int
    window: float
    warmup: int
    transactions: int


FULL = Plan(reps=5, window=3.0, warmup=20, transactions=300)
QUICK = Plan(reps=1, window=0.5, warmup=3, transactions=20)


@dataclass(frozen=True, slots=True)
class Sample:
    """One repetition: idle time added (median, p99, max; ms), transactions per second, the wire limit."""

    idle_median: float
    idle_p99: float
    idle_max: float
    rate: float
    limit: float


def wire_limit(bus: ModbusRtuBus) -> float:
    """Transactions per second the line allows for this request/reply pair, with both silences."""
    return 1.0 / ((REQUEST_BYTES + REPLY_BYTES) * bus.char_time + 2 * bus.frame_gap)


def sample(bus: ModbusRtuBus, data: dict[str, Any], start: float, end: float) -> Sample:
    """The slave's timeline between `start` and `end` (monotonic) as idle times and a rate."""
    pairs = [p for p in data["timeline"] if start <= p[0] <= end and p[1] > 0]
    idle = sorted((b[0] - a[1] - data["gap"]) * 1000 for a, b in itertools.pairwise(pairs))
    if not idle:
        raise RuntimeError("no transactions in the measured window")
    p99 = idle[min(len(idle) - 1, int(0.99 * len(idle)))]
    rate = (len(pairs) - 1) / (pairs[-1][0] - pairs[0][0])  # request to request: no partial transaction counted
    return Sample(statistics.median(idle), p99, idle[-1], rate, wire_limit(bus))


@contextlib.asynccontextmanager
async def paced_slave(bus: ModbusRtuBus, timeline: Path) -> AsyncIterator[None]:
    """The paced slave in its own process; its timeline is in `timeline` once this has exited."""
    args = ["-m", "tools.sim.rtu", "--link", bus.device, "--baudrate", str(bus.baudrate), "--parity",
            bus.parity.value, "--units", ",".join(map(str, UNITS)), "--paced", "--timeline", str(timeline)]
    async with child(*args) as sim:
        await read_line(sim, 10, "the simulator's ready line")
        yield


Master = Callable[[ModbusRtuBus, Path, Plan], Awaitable[tuple[float, float]]]


async def repetition(baudrate: int, parity: Parity, plan: Plan, master: Master) -> Sample:
    """One measurement: a fresh paced slave, driven by `master`, which returns its measured window."""
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-rtu-") as tmpdir:
        tmp = Path(tmpdir)
        bus = ModbusRtuBus("rs485", str(tmp / "ttyRTU"), baudrate=baudrate, parity=parity, timeout=0.2)
        async with paced_slave(bus, tmp / "timeline.json"):
            start, end = await master(bus, tmp, plan)
        return sample(bus, json.loads((tmp / "timeline.json").read_text()), start, end)


# -- the masters ---------------------------------------------------------------------------------------------


def render_map(bus: ModbusRtuBus, socket: str, sfx: str) -> tuple[str, list[str]]:
    """Three devices on the line (units 1-3), ten holding registers each; the map and its segment names."""
    lines = ["gateway:", '  shm: {mode: "0600", group: null}', f"  control_socket: {socket}", "buses:",
             f"  rs485: {{kind: modbus_rtu, device: {bus.device}, baudrate: {bus.baudrate}, "
             f"parity: {bus.parity.value}, stopbits: 1, timeout: 200ms}}", "devices:"]
    names = []
    for unit in UNITS:
        name = f"bench_rtu{unit}_{sfx}"
        names.append(name)
        lines += [f"  dev{unit}:", "    bus: rs485", f"    unit_id: {unit}", "    poll: 1ms", "    segments:",
                  f"      {name}:", "        direction: to_ros", "        fields:"]
        lines += [f"          r{i}: {{type: UINT, from: {{holding: {i}}}}}" for i in range(REGISTERS)]
    return "\n".join(lines) + "\n", names


async def daemon(bus: ModbusRtuBus, tmp: Path, plan: Plan) -> tuple[float, float]:
    """gatewayd on the three-device map: the window measured after every device polled `warmup` times."""
    sfx = suffix()
    socket = str(tmp / "control.sock")
    text, names = render_map(bus, socket, sfx)
    (tmp / "map.yaml").write_text(text)
    log = open(tmp / "gatewayd.log", "wb")  # noqa: SIM115 - closed below, after the child is gone
    try:
        args = ("-m", "gatewayd.runtime.daemon", "--config", str(tmp / "map.yaml"), "--control-socket", socket,
                "--log", "json")
        async with child(*args, stdout=log) as proc:

            async def warm() -> bool:
                if proc.returncode is not None:
                    raise RuntimeError(f"gatewayd exited {proc.returncode}:\n{tail(log.name)}")
                devices = (await request(socket, "status"))["status"]["devices"]
                return all(d["polls"] >= plan.warmup and d["state"] == "GOOD" for d in devices.values())

            await until(warm, 30.0, "gatewayd to poll every device")
            start = time.monotonic()
            await asyncio.sleep(plan.window)  # the measured window: the daemon polls on its own meanwhile
            return start, time.monotonic()
    finally:
        log.close()
        for name in names:
            unlink(name)


async def driver_alone(bus: ModbusRtuBus, tmp: Path, plan: Plan) -> tuple[float, float]:
    """`ModbusRtuDriver` in this process, reading back to back round-robin over the units."""
    requests = [ReadRequest(Table.HOLDING, 0, REGISTERS)]
    async with ModbusRtuDriver(bus) as driver:
        for i in range(5):
            await driver.read(UNITS[i % len(UNITS)], requests)
        start = time.monotonic()
        for i in range(plan.transactions):
            await driver.read(UNITS[i % len(UNITS)], requests)
        return start, time.monotonic()


async def pymodbus_client(bus: ModbusRtuBus, tmp: Path, plan: Plan) -> tuple[float, float]:
    """pymodbus's AsyncModbusSerialClient doing what `driver_alone` does."""
    client = AsyncModbusSerialClient(bus.device, baudrate=bus.baudrate, parity=bus.parity.value,
                                     stopbits=bus.stopbits, timeout=0.5, retries=0, reconnect_delay=0)
    if not await client.connect():
        raise RuntimeError("pymodbus's serial client did not open the pty")
    try:
        for i in range(5):
            await client.read_holding_registers(0, count=REGISTERS, device_id=UNITS[i % len(UNITS)])
        start = time.monotonic()
        for i in range(plan.transactions):
            await client.read_holding_registers(0, count=REGISTERS, device_id=UNITS[i % len(UNITS)])
        return start, time.monotonic()
    finally:
        client.close()


# -- figures -------------------------------------------------------------------------------------------------


def line_figures(who: str, line: str, samples: list[Sample], targets: bool) -> list[Figure]:
    """Idle median and p99, and the rate against the wire limit, of one master on one line."""
    medians = Stat.of([s.idle_median for s in samples])
    p99s = Stat.of([s.idle_p99 for s in samples])
    ratio = ratios([s.rate for s in samples], [s.limit for s in samples])
    worst = max(s.idle_max for s in samples)
    return [
        Figure("rtu", f"{who}: idle added beyond the silence, median ({line})", "ms", medians,
               target=f"< {IDLE_MEDIAN_MS} ms" if targets else "", met=medians.median < IDLE_MEDIAN_MS if targets
               else None),
        Figure("rtu", f"{who}: idle added beyond the silence, p99 ({line})", "ms", p99s,
               target=f"< {IDLE_P99_MS} ms" if targets else "", met=p99s.median < IDLE_P99_MS if targets else None,
               note=f"max {worst:.3f} ms"),
        Figure("rtu", f"{who}: transactions/s, read {REGISTERS} registers ({line})", "tx/s",
               Stat.of([s.rate for s in samples]), baseline=Stat.of([s.limit for s in samples]),
               baseline_name="wire limit", ratio=ratio, target=f">= {RATE_TARGET:.0%} of the wire limit"
               if targets else "", met=ratio.median >= RATE_TARGET if targets else None),
    ]


def pymodbus_figures(samples: list[Sample]) -> list[Figure]:
    """The silence pymodbus's client keeps (against the required one) and its rate, for comparison."""
    gap = ModbusRtuBus("", "", baudrate=115200, parity=Parity.NONE).frame_gap * 1000
    kept = [s.idle_median + gap for s in samples]
    return [
        Figure("rtu", "pymodbus AsyncModbusSerialClient: silence kept before a request, median (115200 8N1)",
               "ms", Stat.of(kept), baseline=Stat.of([gap] * len(kept)), baseline_name="required silence",
               ratio=ratios(kept, [gap] * len(kept)), target="for comparison",
               note="below 1x: the spec's inter-frame silence is not kept"),
        Figure("rtu", "pymodbus AsyncModbusSerialClient: transactions/s (115200 8N1)", "tx/s",
               Stat.of([s.rate for s in samples]), baseline=Stat.of([s.limit for s in samples]),
               baseline_name="wire limit", ratio=ratios([s.rate for s in samples], [s.limit for s in samples]),
               target="for comparison", note="above 1x only by not keeping the silence"),
    ]


async def run(quick: bool) -> list[Figure]:
    """Every figure of this benchmark (the interface of `python -m tools.bench`)."""
    plan = QUICK if quick else FULL
    figures: list[Figure] = []
    for baudrate, parity in LINES:
        line = f"{baudrate} 8{parity.value}1"
        samples = [await repetition(baudrate, parity, plan, daemon) for _ in range(plan.reps)]
        figures += line_figures("gatewayd", line, samples, targets=True)
        samples = [await repetition(baudrate, parity, plan, driver_alone) for _ in range(plan.reps)]
        figures += line_figures("driver alone", line, samples, targets=False)
    samples = [await repetition(115200, Parity.NONE, plan, pymodbus_client) for _ in range(plan.reps)]
    return figures + pymodbus_figures(samples)


def main(argv: list[str] | None = None) -> int:
    """Run this benchmark alone and print its table."""
    from tools.bench.__main__ import table  # the shared table format

    parser = argparse.ArgumentParser(prog="python -m tools.bench.rtu", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    print(table(asyncio.run(run(args.quick))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
