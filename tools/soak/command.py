"""The soak's writer: commands into the conveyor's command segment, each answer paired with its command by
writer sequence, and every Nth APPLIED value read back from the PLC simulator over Modbus.

A command is `speed_setpoint` alternating between two in-range values (so each one is a real write, never the
"device already has it" answer), written at `rate` on average (each interval 0.5 to 1.5 periods, seeded) with
`gatewayd.shm.peer.Peer.write`, which returns its writer sequence. The sidecar is polled about every
millisecond; when `applied_seq` equals a command's sequence, that command is answered, with the latency from the
write to that look. A command whose sequence `applied_seq` passed over without stopping at it was *superseded*
(two writes fell into one look of the daemon: only the newer one is a command the daemon saw); one never
answered within `timeout` is *unanswered*, a failure.
"""

from __future__ import annotations

import asyncio
import random
import statistics
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from pymodbus.client import AsyncModbusTcpClient

from gatewayd.errors import SegmentError
from gatewayd.model import Config, ModbusTcpBus, Register, Result, Segment
from gatewayd.shm.layout import layout_of
from gatewayd.shm.peer import Peer

FIELD = "speed_setpoint"
VALUES = (0.8, 1.2)  # m/s, inside the map's 0..2.5: APPLIED is the only right answer


@dataclass(frozen=True, slots=True)
class Sent:
    """A command in flight: its value and when it was written (monotonic s)."""

    value: float
    at: float
    verify: bool


@dataclass
class CommandStats:
    """Everything the writer counted."""

    sent: int = 0
    answered: int = 0
    superseded: int = 0
    unanswered: list[int] = field(default_factory=list)
    late: list[dict[str, Any]] = field(default_factory=list)  # answered (or passed over) after `timeout`
    write_errors: int = 0
    results: Counter[str] = field(default_factory=Counter)
    latencies: list[float] = field(default_factory=list)
    verified: int = 0
    mismatches: list[dict[str, Any]] = field(default_factory=list)
    verify_errors: int = 0
    max_send_gap: float = 0.0

    def summary(self) -> dict[str, Any]:
        lat = sorted(self.latencies)
        p99 = statistics.quantiles(lat, n=100, method="inclusive")[98] if len(lat) >= 2 else (lat[0] if lat else None)
        return {
            "sent": self.sent, "answered": self.answered, "superseded": self.superseded,
            "unanswered": len(self.unanswered), "unanswered_seqs": self.unanswered[:20], "late": self.late[:20],
            "write_errors": self.write_errors, "results": dict(self.results),
            "latency_ms": {"median": _ms(statistics.median(lat)) if lat else None, "p99": _ms(p99),
                           "max": _ms(lat[-1]) if lat else None},
            "verified_at_device": self.verified, "device_mismatches": self.mismatches[:20],
            "verify_errors": self.verify_errors, "max_send_gap_s": round(self.max_send_gap, 3),
        }


def _ms(s: float | None) -> float | None:
    return None if s is None else round(s * 1000, 2)


def _f32(value: float) -> float:
    """What a float32 register pair holds for `value`."""
    return float(struct.unpack(">f", struct.pack(">f", value))[0])


def conveyor_cmd(config: Config) -> tuple[Segment, ModbusTcpBus, int]:
    """The conveyor's command segment, its bus and unit id (a demo map or a copy of it)."""
    device = config.device("conveyor")
    segment = next(s for s in device.segments if s.name.startswith("conveyor_cmd"))
    bus = config.bus(device.bus)
    assert isinstance(bus, ModbusTcpBus), bus
    return segment, bus, device.unit_id


class Commander:
    """Writes commands at `rate` Hz until stopped; `stats` holds what happened."""

    def __init__(self, config: Config, *, rate: float = 5.0, verify_every: int = 10, timeout: float = 2.0) -> None:
        self.segment, self.bus, self.unit = conveyor_cmd(config)
        target = self.segment.field(FIELD).target
        assert isinstance(target, Register), target
        self.address = target.address
        self.period = 1.0 / rate
        self.verify_every = verify_every
        self.timeout = timeout
        self.stats = CommandStats()
        self._pending: dict[int, Sent] = {}
        self._overdue: dict[int, Sent] = {}  # past `timeout`, still looked for: answered late, or never
        self.started = time.monotonic()
        self._rng = random.Random(0)
        self._peer = Peer(self.segment.name, layout_of(self.segment), write=True)

    async def run(self, stop: asyncio.Event) -> None:
        """Write, poll for answers at ~1 kHz, verify at the device; until `stop` is set, then settle the rest."""
        modbus = AsyncModbusTcpClient(self.bus.host, port=self.bus.port, timeout=1.0, retries=1)
        await modbus.connect()
        try:
            await self._loop(stop, modbus)
            deadline = time.monotonic() + self.timeout
            while self._pending and time.monotonic() < deadline:  # answers to the last commands
                await self._look(modbus)
                await asyncio.sleep(0.001)
            self._expire(float("inf"))
        finally:
            modbus.close()
            self._peer.close()

    async def _loop(self, stop: asyncio.Event, modbus: AsyncModbusTcpClient) -> None:
        next_send = time.monotonic()
        last_send: float | None = None
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_send:
                if last_send is not None:
                    self.stats.max_send_gap = max(self.stats.max_send_gap, now - last_send)
                last_send = now
                self._send(now)
                # The next write 0.5 to 1.5 periods on (0.3 s at most at 5 Hz, well inside the 500 ms deadman): a
                # fixed period would lock to the daemon's poll grid and measure one phase of it, not the spread.
                next_send = now + self.period * self._rng.uniform(0.5, 1.5)
            await self._look(modbus)
            self._expire(time.monotonic())
            await asyncio.sleep(0.001)

    def _send(self, now: float) -> None:
        value = VALUES[self.stats.sent % 2]
        try:
            seq = self._peer.write({FIELD: value})
        except SegmentError:
            self.stats.write_errors += 1
            return
        self.stats.sent += 1
        self._pending[seq] = Sent(value, now, verify=self.stats.sent % self.verify_every == 0)

    async def _look(self, modbus: AsyncModbusTcpClient) -> None:
        try:
            meta = self._peer.read().meta
        except SegmentError:
            return
        now = time.monotonic()
        applied = meta.applied_seq
        self._late(applied, now, meta.result.name)
        sent = self._pending.pop(applied, None)
        for seq in [s for s in self._pending if s < applied]:
            del self._pending[seq]
            self.stats.superseded += 1
        if sent is None:
            return
        self.stats.answered += 1
        self.stats.latencies.append(now - sent.at)
        self.stats.results[meta.result.name] += 1
        if sent.verify and meta.result is Result.APPLIED:
            await self._verify(modbus, applied, sent.value)

    async def _verify(self, modbus: AsyncModbusTcpClient, seq: int, value: float) -> None:
        """The PLC's setpoint registers now, against the value the daemon said APPLIED (no newer command has been
        written yet: this runs inside the writer's loop)."""
        try:
            reply = await modbus.read_holding_registers(self.address, count=2, device_id=self.unit)
        except Exception:
            self.stats.verify_errors += 1
            return
        if reply.isError() or len(reply.registers) != 2:
            self.stats.verify_errors += 1
            return
        held = float(struct.unpack(">f", struct.pack(">HH", *reply.registers))[0])
        self.stats.verified += 1
        if held != _f32(value):
            self.stats.mismatches.append({"seq": seq, "applied": value, "device": held})

    def _expire(self, now: float) -> None:
        for seq in [s for s, c in self._pending.items() if now - c.at > self.timeout]:
            self._overdue[seq] = self._pending.pop(seq)
            self.stats.unanswered.append(seq)

    def _late(self, applied: int, now: float, result: str) -> None:
        """An overdue command answered after all (or passed over): still unanswered in time, but noted so."""
        for seq in [s for s in self._overdue if s <= applied]:
            sent = self._overdue.pop(seq)
            self.stats.late.append({"seq": seq, "sent_at_s": round(sent.at - self.started, 2),
                                    "answered": seq == applied, "result": result if seq == applied else None,
                                    "after_s": round(now - sent.at, 3)})
