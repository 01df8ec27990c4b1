"""The overhead benchmark's baseline: a bare pymodbus asyncio loop doing a map's read plans and nothing else.

    python -m tools.bench.bare --map MAP --polls 500,498 [--warmup 20] [--limit 120]

For each device of the map, in one task per device as gatewayd runs them: one client like the driver's
(pymodbus's retries and reconnects off), the same requests (gatewayd.codecs.modbus.plan_reads on the same
fields), on the same fixed-period grid as gatewayd's device loop, for exactly `--polls` polls per device (in
map order) after `--warmup` unmeasured ones. No decode, no segments, no commands: what gatewayd adds on top of
this is the overhead measured. Prints one JSON line: {"cpu_ns", "polls", "wall_s"} of the measured part.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from pymodbus.client import AsyncModbusTcpClient

from gatewayd.codecs.modbus import ReadRequest, plan_reads
from gatewayd.config import load
from gatewayd.model import Bus, Device, Direction, ModbusTcpBus, Table

_READS = {
    Table.COIL: "read_coils",
    Table.DISCRETE: "read_discrete_inputs",
    Table.HOLDING: "read_holding_registers",
    Table.INPUT: "read_input_registers",
}

_Read = tuple[Callable[..., Awaitable[Any]], int, int]


def plan_of(device: Device) -> tuple[ReadRequest, ...]:
    """The device's read plan exactly as gatewayd's device task makes it."""
    fields = [f for s in device.segments if s.direction is Direction.TO_ROS for f in s.fields]
    return tuple(plan_reads(fields, max_gap=device.max_gap))


async def connect(bus: Bus) -> AsyncModbusTcpClient:
    """A client set up as gatewayd's Modbus TCP driver sets up its own (the benchmark maps use only that kind)."""
    if not isinstance(bus, ModbusTcpBus):
        raise TypeError(f"bus {bus.name} is {bus.kind}: the bare loop speaks Modbus TCP only")
    client = AsyncModbusTcpClient(bus.host, port=bus.port, reconnect_delay=0, timeout=bus.timeout, retries=0)
    if not await client.connect():
        raise RuntimeError(f"cannot connect to {bus.host}:{bus.port}")
    return client


async def poll_loop(reads: Sequence[_Read], unit: int, period: float, polls: int) -> None:
    """`polls` polls of the plan on a fixed grid (a late poll skips missed slots), as gatewayd's loop does."""
    loop = asyncio.get_running_loop()
    due = loop.time()
    for _ in range(polls):
        for read, address, count in reads:
            reply = await read(address, count=count, device_id=unit)
            if reply.isError():
                raise RuntimeError(f"exception response {reply}")
        due += period
        now = loop.time()
        if due <= now:
            due += (math.floor((now - due) / period) + 1) * period
        await asyncio.sleep(due - now)


async def run(map_path: str, polls: Sequence[int], warmup: int) -> dict[str, float]:
    """Connect every device, run the warm-up polls, then the measured ones; their CPU ns, poll count, wall s."""
    config = load(map_path)
    if len(polls) != len(config.devices):
        raise SystemExit(f"--polls has {len(polls)} counts, the map has {len(config.devices)} devices")
    jobs: list[tuple[list[_Read], int, float]] = []
    clients = []
    for device in config.devices:
        client = await connect(config.bus(device.bus))
        clients.append(client)
        reads = [(getattr(client, _READS[r.table]), r.address, r.count) for r in plan_of(device)]
        jobs.append((reads, device.unit_id, device.poll))
    try:
        await asyncio.gather(*(poll_loop(reads, unit, period, warmup) for reads, unit, period in jobs))
        cpu0, wall0 = time.process_time_ns(), time.monotonic()
        await asyncio.gather(*(poll_loop(r, u, p, n) for (r, u, p), n in zip(jobs, polls, strict=True)))
        cpu1, wall1 = time.process_time_ns(), time.monotonic()
    finally:
        for client in clients:
            client.close()
    return {"cpu_ns": cpu1 - cpu0, "polls": sum(polls), "wall_s": wall1 - wall0}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: prints the JSON result line the overhead benchmark reads."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.bare", description=__doc__)
    parser.add_argument("--map", required=True)
    parser.add_argument("--polls", required=True, help="measured polls per device, comma-separated, map order")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--limit", type=float, default=300.0, help="give up after this many seconds")
    args = parser.parse_args(argv)
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    polls = [int(p) for p in args.polls.split(",")]

    async def bounded() -> dict[str, float]:
        return await asyncio.wait_for(run(args.map, polls, args.warmup), args.limit)

    print(json.dumps(asyncio.run(bounded())), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
