"""A CAN battery charger described by tests/data/charger.dbc, behind an slcan pseudo-terminal.

    python -m tools.sim.charger --slcan LINK [--dbc FILE] [--period 100ms]

The charger sits on a python-can virtual bus inside this process; `tools.sim.slcan.SlcanBridge` carries every
frame across a pty as slcan text, so gatewayd (`interface: slcan, channel: LINK`) runs its real slcan path.
It prints `charger LINK`, then `ready`, and runs until SIGTERM.

Behaviour, encoded and decoded with gatewayd's own DBC codec:
- ChargerStatus every period: output voltage ramps towards VoltageLimit (a tenth of the gap per frame) while
  enabled, current is CurrentLimit while charging; State Off/Charging; Counter counts frames modulo 16.
- ChargerControl with Enable=1 starts charging; without a control frame for 500 ms it stops on its own (what
  real chargers do when their controller dies). Each change prints a line: `enable 1`, `enable 0` (a control
  frame said so) or `control timeout`.
- SIGUSR1: the next status frames are sent 3 bytes short (3 of them), as a faulty node would.
- SIGUSR2: fall silent / speak again (the test of stale_after).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import can

from gatewayd.codecs.dbc import MessageCodec
from gatewayd.model import Value
from gatewayd.protocols.dbc import load_codecs

DBC = Path(__file__).resolve().parent.parent.parent / "tests" / "data" / "charger.dbc"
CONTROL_TIMEOUT = 0.5


class Charger:
    """The charger's state, advanced once per status frame."""

    def __init__(self, codecs: Mapping[str, MessageCodec]) -> None:
        self.status = codecs["ChargerStatus"]
        self.control = codecs["ChargerControl"]
        self.enabled = False
        self.voltage_limit = 0.0
        self.current_limit = 0.0
        self.voltage = 0.0
        self.counter = 0
        self.last_control = 0.0
        self.controls = 0
        self.short_frames = 0
        self.silent = False

    def receive(self, msg: can.Message) -> None:
        """A frame from the bus: ChargerControl updates the set points; anything else is ignored."""
        if msg.arbitration_id != self.control.frame_id or msg.is_extended_id:
            return
        values = self.control.decode(msg.data)
        enabled = bool(values["ChargerControl.Enable"])
        if enabled != self.enabled:
            print(f"enable {int(enabled)}", flush=True)
        self.enabled = enabled
        self.voltage_limit = float(values["ChargerControl.VoltageLimit"])
        self.current_limit = float(values["ChargerControl.CurrentLimit"])
        self.last_control = time.monotonic()
        self.controls += 1

    def frame(self) -> bytes:
        """The next ChargerStatus payload."""
        if self.enabled and time.monotonic() - self.last_control > CONTROL_TIMEOUT:
            self.enabled = False  # the controller went quiet: stop on our own
            print("control timeout", flush=True)
        target = self.voltage_limit if self.enabled else 0.0
        self.voltage += (target - self.voltage) / 10
        charging = self.enabled and self.voltage_limit > 0
        values: dict[str, Value] = {
            "ChargerStatus.OutputVoltage": round(self.voltage, 1),
            "ChargerStatus.OutputCurrent": self.current_limit if charging else 0.0,
            "ChargerStatus.Temperature": 35 if charging else 25,
            "ChargerStatus.State": 2 if charging else 0,
            "ChargerStatus.Fault": 0,
            "ChargerStatus.Counter": self.counter,
            "ChargerStatus.AcVoltage": 230.0,
        }
        self.counter = (self.counter + 1) % 16
        data = self.status.encode(values)
        if self.short_frames:
            self.short_frames -= 1
            return data[:-3]
        return data


async def _serve(link: Path, dbc: Path, period: float) -> None:
    from tools.sim.slcan import SlcanBridge

    channel = f"charger-sim-{id(link)}"
    charger = Charger(load_codecs(str(dbc)))
    device_bus = can.Bus(interface="virtual", channel=channel)
    bridge = SlcanBridge(link, can.Bus(interface="virtual", channel=channel))
    bridge.start()
    loop = asyncio.get_running_loop()
    notifier = can.Notifier(device_bus, [charger.receive], timeout=0.1, loop=loop)
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    loop.add_signal_handler(signal.SIGUSR1, lambda: setattr(charger, "short_frames", 3))
    loop.add_signal_handler(signal.SIGUSR2, lambda: setattr(charger, "silent", not charger.silent))
    print(f"charger {link}", flush=True)
    print("ready", flush=True)
    due = loop.time()
    while not stop.is_set():
        if not charger.silent:
            device_bus.send(can.Message(arbitration_id=charger.status.frame_id, data=charger.frame(),
                                        is_extended_id=False))
        due += period
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), max(0.0, due - loop.time()))
    notifier.stop(timeout=0.5)
    bridge.stop()
    device_bus.shutdown()
    bridge.bus.shutdown()


def _duration(text: str) -> float:
    for unit, factor in (("ms", 1e-3), ("s", 1.0)):
        if text.endswith(unit):
            return float(text[: -len(unit)]) * factor
    return float(text)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the charger behind an slcan pty until SIGTERM."""
    parser = argparse.ArgumentParser(prog="python -m tools.sim.charger", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--slcan", type=Path, required=True, metavar="LINK", help="symlink to create for the pty")
    parser.add_argument("--dbc", type=Path, default=DBC, help="the charger's DBC (default: the test DBC)")
    parser.add_argument("--period", type=_duration, default=0.1, help="ChargerStatus period (default 100ms)")
    args = parser.parse_args(argv)
    asyncio.run(_serve(args.slcan, args.dbc, args.period))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
