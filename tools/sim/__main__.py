"""Run the demo's simulators until SIGINT/SIGTERM: `python -m tools.sim --config etc/gatewayd.yaml`.

Ports come from the map (the buses of its `conveyor` and `hc10` devices) unless given explicitly; port 0
picks free ports. Once both listen, one line per simulator goes to stdout, `NAME HOST:PORT`, then `ready`.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from tools.sim.conveyor import ConveyorSim
from tools.sim.hc10 import Hc10Sim
from tools.sim.server import SimServer

DEFAULT_PORTS = {"conveyor": 1502, "hc10": 1503}


def _from_map(path: Path, device: str) -> tuple[str, int] | None:
    """(host, port) of a device's bus in a map, read loosely: the simulators do not validate maps."""
    data: Any = yaml.safe_load(path.read_text())
    try:
        bus = data["buses"][data["devices"][device]["bus"]]
        return str(bus.get("host", "127.0.0.1")), int(bus.get("port", 502))
    except (KeyError, TypeError):
        return None


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m tools.sim", description=__doc__)
    parser.add_argument("--config", type=Path, help="a device map; its conveyor and hc10 buses give the ports")
    parser.add_argument("--host", help="address to listen on (default: the map's, else 127.0.0.1)")
    parser.add_argument("--conveyor-port", type=int)
    parser.add_argument("--hc10-port", type=int)
    parser.add_argument("--seed", type=int, default=0, help="seed of the conveyor's part arrivals")
    return parser.parse_args(argv)


def _endpoints(args: argparse.Namespace) -> dict[str, tuple[str, int]]:
    explicit = {"conveyor": args.conveyor_port, "hc10": args.hc10_port}
    endpoints = {}
    for name, default in DEFAULT_PORTS.items():
        host, port = "127.0.0.1", default
        if args.config is not None:
            host, port = _from_map(args.config, name) or (host, port)
        endpoints[name] = (args.host or host, port if explicit[name] is None else explicit[name])
    return endpoints


async def run(argv: Sequence[str] | None = None) -> int:
    """Start both simulators, print their addresses, serve until SIGINT/SIGTERM, stop them; exit status."""
    args = _parse(argv)
    endpoints = _endpoints(args)
    sims: dict[str, SimServer] = {
        "conveyor": ConveyorSim(host=endpoints["conveyor"][0], port=endpoints["conveyor"][1], seed=args.seed),
        "hc10": Hc10Sim(host=endpoints["hc10"][0], port=endpoints["hc10"][1]),
    }
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        for name, sim in sims.items():
            try:
                await sim.start()
            except (OSError, RuntimeError) as exc:
                print(f"{name}: cannot listen on {sim.host}:{sim.port}: {exc}", file=sys.stderr)
                return 1
            print(f"{name} {sim.host}:{sim.port}", flush=True)
        print("ready", flush=True)
        await stop.wait()
        return 0
    finally:
        for sim in sims.values():
            await sim.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; pymodbus's own logging is kept to real errors."""
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    return asyncio.run(run(argv))


if __name__ == "__main__":
    sys.exit(main())
