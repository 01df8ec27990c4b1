"""A battery BMS on the far end of a pseudo-terminal, speaking JBD, Daly or a text format (`frames`).

The driver opens the symlink `link`, which this simulator points at the slave side of a fresh pty; the
simulator answers on the master side with gatewayd's own codecs (`gatewayd.codecs.jbd`, `daly`, `frames`), so it
speaks exactly what the daemon parses. JBD and Daly answer requests; `frames` prints a record every `period`
seconds on its own:

    #<centivolts>,<centiamps>,SOC=<percent>,T=<degC>,<xor8 hex>\r\n      (start "#", separator ",", end CR LF)

The battery model (`Battery`): LiFePO4 cells on a piecewise open-circuit curve with a small internal
resistance, per-cell offsets (imbalance, seeded), a discharge `load` (A) and a `charger` (A) that may be
switched on, temperatures rising with the current, cells balancing above 3.4 V, and protection events on
demand (`protect("short_circuit")`: the bit is reported and the discharge FET opens until `clear()`).
`speed` runs the model faster than real time, so a demo shows the charge falling.

Faults, for the tests: `corrupt_next(n)` flips a byte in the next n replies, `truncate_next(n)` sends only
half of them, `junk = b"..."` goes in front of every reply, `inject(b"...")` puts bytes on the line now,
`mute = True` ignores requests, `unplug()` closes the pty (the driver reads EIO) and `plug()` makes a new one.

Run alone (the demo does): `python -m tools.sim.bms --protocol jbd --link PATH`; it prints `bms PATH`, then
`ready`, and runs until SIGTERM or SIGINT. SIGUSR1 toggles the protection event (`--event`), SIGUSR2 the
charger.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import os
import random
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

from gatewayd.codecs import daly, jbd
from gatewayd.codecs.checksums import CHECKSUMS
from gatewayd.codecs.frames import Deframer, TextFormat, encode_record
from tools.sim.rtu import PtyPort

PROTOCOLS = ("jbd", "daly", "frames")
TEXT_FORMAT = TextFormat(start=b"#", end=b"\r\n", separator=b",", checksum=CHECKSUMS["xor8"])
# Open-circuit voltage of a LiFePO4 cell over its state of charge (0..1): flat between 20 and 90 %.
_OCV = ((0.0, 2.60), (0.05, 3.00), (0.10, 3.15), (0.20, 3.22), (0.50, 3.27), (0.90, 3.33), (0.97, 3.40),
        (1.0, 3.55))
_RESISTANCE = 0.002  # ohm per cell
_BALANCE_ABOVE = 3.40  # V
_DISCHARGE_STOPS = frozenset({"short_circuit", "discharge_overcurrent", "cell_undervoltage", "pack_undervoltage",
                              "discharge_overtemperature", "discharge_undertemperature"})


def _ocv(soc: float) -> float:
    for (s0, v0), (s1, v1) in itertools.pairwise(_OCV):
        if soc <= s1:
            return v0 + (v1 - v0) * (max(soc, s0) - s0) / (s1 - s0)
    return _OCV[-1][1]


@dataclass
class Battery:
    """A pack of `cells` LiFePO4 cells: its charge, load, charger, imbalance, temperatures and protections."""

    cells: int = 16
    temperatures: int = 3
    capacity: float = 100.0  # Ah
    soc: float = 0.8  # 0..1
    load: float = 10.0  # A drawn while the discharge FET is closed
    charger: float = 20.0  # A the charger delivers when on
    charging: bool = False
    cycles: int = 42
    seed: int = 0
    protections: set[str] = field(default_factory=set)
    offsets: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        rng = random.Random(self.seed)
        if not self.offsets:
            self.offsets = [rng.uniform(-0.015, 0.015) for _ in range(self.cells)]
        self._temp_offsets = [rng.uniform(-1.0, 1.0) for _ in range(self.temperatures)]

    @property
    def discharge_fet(self) -> bool:
        return not (self.protections & _DISCHARGE_STOPS)

    @property
    def charge_fet(self) -> bool:
        return not (self.protections & {"cell_overvoltage", "pack_overvoltage", "charge_overcurrent",
                                        "charge_overtemperature", "charge_undertemperature"})

    @property
    def current(self) -> float:
        """A, positive while charging."""
        charge = self.charger if self.charging and self.charge_fet else 0.0
        load = self.load if self.discharge_fet else 0.0
        return charge - load

    def step(self, seconds: float) -> None:
        """Let `seconds` of model time pass at the present current."""
        self.soc = min(1.0, max(0.0, self.soc + self.current * seconds / 3600 / self.capacity))

    def cell_voltages(self) -> list[float]:
        base = _ocv(self.soc) + self.current * _RESISTANCE
        return [max(2.0, base + off) for off in self.offsets]

    def temps(self) -> list[float]:
        return [25.0 + abs(self.current) * 0.05 + off for off in self._temp_offsets]

    @property
    def protection_bits(self) -> int:
        return sum(1 << jbd.PROTECTION_BITS.index(p) for p in self.protections if p in jbd.PROTECTION_BITS)

    @property
    def balance_bits(self) -> int:
        return sum(1 << i for i, v in enumerate(self.cell_voltages()) if v > _BALANCE_ABOVE)

    def basic_info(self) -> jbd.BasicInfo:
        return jbd.BasicInfo(
            voltage=sum(self.cell_voltages()), current=self.current, remaining=self.soc * self.capacity,
            nominal=self.capacity, cycles=self.cycles, manufactured=(2024, 3, 14), balance=self.balance_bits,
            protection=self.protection_bits, version=0x20, soc=round(self.soc * 100), charge_fet=self.charge_fet,
            discharge_fet=self.discharge_fet, cells=self.cells, temperatures=tuple(self.temps()),
        )


class BmsSim:
    """One BMS of `protocol` behind the pty symlink `link`; see the module docstring for faults."""

    def __init__(self, protocol: str, link: Path, battery: Battery | None = None, *, period: float = 1.0,
                 speed: float = 1.0, name: str = "SIM-BMS-0001") -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol {protocol!r} is not one of {', '.join(PROTOCOLS)}")
        self.protocol = protocol
        self.battery = battery or Battery()
        self.period = period
        self.speed = speed
        self.name = name
        self.junk = b""
        self.mute = False
        self.requests = 0
        self.replies = 0
        self._corrupt = 0
        self._truncate = 0
        self._port = PtyPort(link)
        self._deframer: Deframer = jbd.JbdDeframer() if protocol == "jbd" else daly.DalyDeframer()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._printer: asyncio.Task[None] | None = None
        self._stepped = 0.0

    @property
    def plugged(self) -> bool:
        return self._port.master >= 0

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Create the pty and serve it."""
        self._loop = asyncio.get_running_loop()
        self._stepped = self._loop.time()
        self.plug()

    async def stop(self) -> None:
        self.unplug()

    def plug(self) -> None:
        """A new pty at the same path: a driver can open it again."""
        if self.plugged:
            return
        assert self._loop is not None, "start() first"
        master = self._port.open()
        self._loop.add_reader(master, self._readable)
        if self.protocol == "frames":
            self._printer = self._loop.create_task(self._print_loop(), name="bms sim printer")

    def unplug(self) -> None:
        """Close the pty: the driver's descriptor fails (EIO); the symlink is gone until `plug()`."""
        if not self.plugged:
            return
        assert self._loop is not None
        self._loop.remove_reader(self._port.master)
        if self._printer is not None:
            self._printer.cancel()
            self._printer = None
        self._port.close()

    def corrupt_next(self, count: int = 1) -> None:
        """Flip one byte in each of the next `count` replies (or records)."""
        self._corrupt += count

    def truncate_next(self, count: int = 1) -> None:
        """Send only the first half of each of the next `count` replies."""
        self._truncate += count

    def inject(self, data: bytes) -> None:
        """Bytes on the line now."""
        self._send(data)

    def protect(self, name: str) -> None:
        """A protection event: `name` (jbd.PROTECTION_BITS) active until `clear()`."""
        if name not in jbd.PROTECTION_BITS:
            raise ValueError(f"unknown protection {name!r}")
        self.battery.protections.add(name)

    def clear(self) -> None:
        self.battery.protections.clear()

    # -- the line ---------------------------------------------------------------------------------------------

    def _advance(self) -> None:
        assert self._loop is not None
        now = self._loop.time()
        self.battery.step((now - self._stepped) * self.speed)
        self._stepped = now

    def _readable(self) -> None:
        try:
            data = os.read(self._port.master, 4096)
        except (BlockingIOError, InterruptedError, OSError):
            return
        if self.protocol == "frames":
            return  # it prints on its own and takes no requests
        for frame in self._deframer.feed(data):
            self.requests += 1
            if not self.mute:
                self._advance()
                self._answer(frame)

    def _answer(self, frame: bytes) -> None:
        if self.protocol == "jbd" and frame[1] == jbd.READ:
            self._reply([self._jbd(frame[2])])
        elif self.protocol == "daly" and frame[1] == daly.HOST:
            command = frame[2]
            self._reply([daly.encode_frame(daly.BMS, command, data) for data in self._daly(command)])

    def _jbd(self, register: int) -> bytes:
        b = self.battery
        if register == jbd.BASIC_INFO:
            return jbd.encode_response(register, jbd.encode_basic(b.basic_info()))
        if register == jbd.CELL_VOLTAGES:
            return jbd.encode_response(register, jbd.encode_cells(b.cell_voltages()))
        if register == jbd.DEVICE_NAME:
            return jbd.encode_response(register, self.name.encode())
        return jbd.encode_response(register, b"", status=jbd.ERROR)

    def _daly(self, command: int) -> list[bytes]:
        b = self.battery
        cells = b.cell_voltages()
        temps = b.temps()
        if command == daly.SOC:
            return [daly.encode_soc(sum(cells), b.current, b.soc * 100)]
        if command == daly.MINMAX_CELL:
            hi, lo = max(cells), min(cells)
            return [daly.encode_minmax_cell(hi, cells.index(hi) + 1, lo, cells.index(lo) + 1)]
        if command == daly.MINMAX_TEMP:
            hi, lo = max(temps), min(temps)
            return [daly.encode_minmax_temp(hi, temps.index(hi) + 1, lo, temps.index(lo) + 1)]
        if command == daly.MOS:
            state = 1 if b.current > 0 else 2 if b.current < 0 else 0
            return [daly.encode_mos(daly.Mos(state, b.charge_fet, b.discharge_fet, b.soc * b.capacity))]
        if command == daly.STATUS:
            return [daly.encode_status(daly.Status(b.cells, b.temperatures, b.charging, b.load > 0, b.cycles))]
        if command == daly.CELLS:
            return daly.encode_cells(cells)
        if command == daly.TEMPERATURES:
            return daly.encode_temps(temps)
        if command == daly.BALANCE:
            return [daly.encode_balance(b.balance_bits)]
        if command == daly.FAILURES:
            return [daly.encode_failures(daly.flags_of(b.protection_bits))]
        return []

    def _record(self) -> bytes:
        b = self.battery
        parts = [str(round(sum(b.cell_voltages()) * 100)), str(round(b.current * 100)), f"SOC={round(b.soc * 100)}",
                 f"T={b.temps()[0]:.1f}"]
        return encode_record(TEXT_FORMAT, parts)

    async def _print_loop(self) -> None:
        while True:
            if not self.mute:
                self._advance()
                self._reply([self._record()])
            await asyncio.sleep(self.period)

    def _reply(self, frames: Sequence[bytes]) -> None:
        out = bytearray()
        for frame in frames:
            data = bytearray(frame)
            if self._corrupt > 0:
                self._corrupt -= 1
                data[len(data) // 2] ^= 0x5A
            if self._truncate > 0:
                self._truncate -= 1
                data = data[: len(data) // 2]
            out += self.junk + data
        self.replies += 1
        self._send(bytes(out))

    def _send(self, data: bytes) -> None:
        if not self.plugged:
            return
        with contextlib.suppress(BlockingIOError, InterruptedError, OSError):
            os.write(self._port.master, data)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m tools.sim.bms", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--protocol", choices=PROTOCOLS, default="jbd")
    parser.add_argument("--link", type=Path, required=True, help="the symlink to create (a serial bus's device)")
    parser.add_argument("--cells", type=int, default=16)
    parser.add_argument("--temperatures", type=int, default=3)
    parser.add_argument("--capacity", type=float, default=100.0, help="Ah")
    parser.add_argument("--soc", type=float, default=0.8, help="initial state of charge, 0..1")
    parser.add_argument("--load", type=float, default=10.0, help="discharge current, A")
    parser.add_argument("--charger", type=float, default=20.0, help="charge current when on, A")
    parser.add_argument("--charging", action="store_true", help="start with the charger on")
    parser.add_argument("--period", type=float, default=1.0, help="frames: seconds between records")
    parser.add_argument("--speed", type=float, default=1.0, help="model time per real second")
    parser.add_argument("--event", default="discharge_overcurrent", choices=jbd.PROTECTION_BITS,
                        help="the protection SIGUSR1 toggles")
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


async def _serve(args: argparse.Namespace) -> None:
    battery = Battery(cells=args.cells, temperatures=args.temperatures, capacity=args.capacity, soc=args.soc,
                      load=args.load, charger=args.charger, charging=args.charging, seed=args.seed)
    sim = BmsSim(args.protocol, args.link, battery, period=args.period, speed=args.speed)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def toggle_event() -> None:
        if args.event in battery.protections:
            sim.clear()
        else:
            sim.protect(args.event)

    def toggle_charger() -> None:
        battery.charging = not battery.charging

    loop.add_signal_handler(signal.SIGUSR1, toggle_event)
    loop.add_signal_handler(signal.SIGUSR2, toggle_charger)
    async with sim:
        print(f"bms {args.link}", flush=True)
        print("ready", flush=True)
        await stop.wait()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `python -m tools.sim.bms`."""
    args = _parse(argv)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_serve(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
