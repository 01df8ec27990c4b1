"""Wait until every Modbus TCP bus of a map accepts connections (the demo's start-up gate)."""

from __future__ import annotations

import argparse
import socket
import sys
import time

from gatewayd.config import load


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--map", required=True)
    parser.add_argument("--timeout", type=float, default=10.0)
    args = parser.parse_args(argv)
    config = load(args.map)
    deadline = time.monotonic() + args.timeout
    for bus in config.buses:
        while True:
            try:
                with socket.create_connection((bus.host, bus.port), timeout=0.5):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    print(f"wait_port: {bus.name} at {bus.host}:{bus.port} not up", file=sys.stderr)
                    return 1
                time.sleep(0.1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
