"""Run the demo's simulators until SIGINT/SIGTERM: `python -m tools.sim --config etc/gatewayd.yaml`.

Ports come from the map (the buses of its `conveyor` and `hc10` devices) unless given explicitly; port 0
picks free ports. Once all listen, one line per simulator goes to stdout, `NAME HOST:PORT`, then `ready`.

The I/O-module simulators run only when asked for: `--io8-port N` (the 8 DI / 8 DO module, profile
modbus_io_8di8do) and `--zones-port N` (the module with a laser scanner, profile safety_zone_selector) as
Modbus TCP servers, and `--rtu [LINK]`: both modules as RTU units (`--io8-unit`, `--zones-unit`; 3 and 4 as
in the issue's map) on a pseudo-terminal whose symlink LINK (default: in a fresh temporary folder) a
modbus_rtu bus names as its `device`; its line reads `rtu LINK`.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import shutil
import signal
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import yaml

from gatewayd.model import ModbusRtuBus, Parity
from tools.sim.conveyor import ConveyorSim
from tools.sim.hc10 import Hc10Sim
from tools.sim.io8 import Io8Model, Io8Sim, ModuleLine
from tools.sim.zones import ZoneModel, ZoneSim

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
    parser.add_argument("--io8-port", type=int, help="also serve the 8 DI / 8 DO module over TCP (0: a free port)")
    parser.add_argument("--zones-port", type=int, help="also serve the zone-selector module over TCP")
    parser.add_argument("--rtu", nargs="?", const="", metavar="LINK",
                        help="also put both modules on an RTU line: a pty behind the symlink LINK")
    parser.add_argument("--io8-unit", type=int, default=3, help="unit id of the 8 DI / 8 DO module on the line")
    parser.add_argument("--zones-unit", type=int, default=4, help="unit id of the zone-selector module")
    parser.add_argument("--rtu-baudrate", type=int, default=115200)
    parser.add_argument("--rtu-parity", choices=[p.value for p in Parity], default="N")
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


class _Sim(Protocol):
    async def start(self) -> None: ...
    async def stop(self) -> None: ...


def _where(sim: _Sim) -> str:
    """What a simulator's stdout line shows: HOST:PORT, or the symlink of an RTU line."""
    if isinstance(sim, ModuleLine):
        return sim.bus.device
    host, port = getattr(sim, "host", "?"), getattr(sim, "port", "?")
    return f"{host}:{port}"


def _sims(args: argparse.Namespace, scratch: Path | None) -> dict[str, _Sim]:
    endpoints = _endpoints(args)
    sims: dict[str, _Sim] = {
        "conveyor": ConveyorSim(host=endpoints["conveyor"][0], port=endpoints["conveyor"][1], seed=args.seed),
        "hc10": Hc10Sim(host=endpoints["hc10"][0], port=endpoints["hc10"][1]),
    }
    host = args.host or "127.0.0.1"
    if args.io8_port is not None:
        sims["io8"] = Io8Sim(host=host, port=args.io8_port)
    if args.zones_port is not None:
        sims["zones"] = ZoneSim(host=host, port=args.zones_port)
    if args.rtu is not None:
        link = Path(args.rtu) if args.rtu else (scratch or Path(".")) / "ttyRTU"
        bus = ModbusRtuBus("rtu", str(link), baudrate=args.rtu_baudrate, parity=Parity(args.rtu_parity))
        sims["rtu"] = ModuleLine(bus, {args.io8_unit: Io8Model(), args.zones_unit: ZoneModel()})
    return sims


async def run(argv: Sequence[str] | None = None) -> int:
    """Start the simulators, print their addresses, serve until SIGINT/SIGTERM, stop them; exit status."""
    args = _parse(argv)
    if args.rtu is not None and args.io8_unit == args.zones_unit:
        print("--io8-unit and --zones-unit must differ", file=sys.stderr)
        return 2
    scratch = Path(tempfile.mkdtemp(prefix="gatewayd-sim-")) if args.rtu == "" else None
    sims = _sims(args, scratch)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    started: list[_Sim] = []
    try:
        for name, sim in sims.items():
            try:
                await sim.start()
            except (OSError, RuntimeError) as exc:
                print(f"{name}: cannot serve on {_where(sim)}: {exc}", file=sys.stderr)
                return 1
            started.append(sim)
            print(f"{name} {_where(sim)}", flush=True)
        print("ready", flush=True)
        await stop.wait()
        return 0
    finally:
        for sim in reversed(started):
            await sim.stop()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; pymodbus's own logging is kept to real errors."""
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    return asyncio.run(run(argv))


if __name__ == "__main__":
    sys.exit(main())
