"""Wait until every bus of a map is there: TCP buses accept connections, serial lines' devices exist (the demo's
start-up gate)."""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time

from gatewayd.config import load
from gatewayd.model import Bus, CanBus, CanopenBus, ModbusRtuBus, ModbusUdpBus, SerialBus


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--map", required=True)
    parser.add_argument("--timeout", type=float, default=10.0)
    args = parser.parse_args(argv)
    config = load(args.map)
    deadline = time.monotonic() + args.timeout
    for bus in config.buses:
        while not _up(bus):
            if time.monotonic() > deadline:
                print(f"wait_port: bus {bus.name} not up", file=sys.stderr)
                return 1
            time.sleep(0.1)
    return 0


def _up(bus: Bus) -> bool:
    if isinstance(bus, ModbusRtuBus | SerialBus):
        return os.path.exists(bus.device)
    if isinstance(bus, CanopenBus | CanBus):  # an slcan adapter is a tty; other interfaces cannot be probed
        return bus.interface != "slcan" or os.path.exists(bus.channel.split("@")[0])
    if isinstance(bus, ModbusUdpBus):
        return True  # nothing to connect to: a datagram server cannot be probed without a request
    try:
        with socket.create_connection((bus.host, bus.port), timeout=0.5):
            return True
    except OSError:
        return False


if __name__ == "__main__":
    sys.exit(main())
