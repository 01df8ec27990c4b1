"""The overhead benchmark's devices: N conveyor-shaped SimServers in one process of their own.

    python -m tools.bench.farm --count 16 [--lifetime 900]

Prints `{"ports": [...]}` then `ready`, serves until SIGTERM/SIGINT or `--lifetime` seconds. The servers run
apart from the daemon and the baseline so that their CPU time is counted in neither. Every server holds the
same plausible conveyor values (docs/devices/conveyor.md), so the daemon decodes real numbers and text.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
from collections.abc import Sequence

from gatewayd.model import Encoding, Register, Table
from tools.sim.server import SimServer

# What every simulated conveyor holds: (register, raw value), the fields of overhead.STATE_FIELDS.
VALUES: tuple[tuple[Register, int | float | str | bool], ...] = (
    (Register(Table.COIL, 0, Encoding.BIT), True),
    (Register(Table.HOLDING, 10, Encoding.FLOAT32), 1.25),
    (Register(Table.INPUT, 4, Encoding.UINT32), 123456),
    (Register(Table.HOLDING, 20, Encoding.INT16), 652),
    (Register(Table.HOLDING, 30, Encoding.STRING, count=8), "BOX-0042"),
)


async def serve(count: int, lifetime: float) -> int:
    """Start `count` servers, print their ports, serve until a signal or the lifetime runs out."""
    sims = [SimServer(size=64) for _ in range(count)]
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        for sim in sims:
            await sim.start()
            for register, raw in VALUES:
                await sim.set(register, raw)
        print(json.dumps({"ports": [sim.port for sim in sims]}), flush=True)
        print("ready", flush=True)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), lifetime)
        return 0
    finally:
        for sim in sims:
            await sim.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `python -m tools.bench.farm`."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.farm", description=__doc__)
    parser.add_argument("--count", type=int, default=1)
    parser.add_argument("--lifetime", type=float, default=900.0, help="exit after this many seconds at most")
    args = parser.parse_args(argv)
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    return asyncio.run(serve(args.count, args.lifetime))


if __name__ == "__main__":
    sys.exit(main())
