"""CiA 402 TPDOs into segments: frames per second, CPU per frame and PDO-arrival-to-segment latency.

The same method as tools/bench/can.py (which measures the DBC path), on the CANopen path: the real runtime
(`Gateway` on a map with one `cia402_drive` on a python-can `virtual` channel) boots a simulated drive
(tools/sim/cia402.py: NMT, SDO configuration, read-back), then the simulator leaves the bus and a sender thread
paces TPDO1 frames (statusword + velocity actual, 6 bytes, the drive's own COB-ID 0x182) at 7,400 a second,
one by one and in 10 ms bursts. Every frame goes through python-can, canio's hand-over to the loop, canopen's
`notify` dispatch, the precompiled PDO layout, the state machine bookkeeping, `Sink.publish`, pack and the shm
publish of the drive's state segment. Measured as in can.py: rate into the segment, frames lost, CPU of the
process minus the sender's own per frame and as a share of a core, latency `bus.send` → shm publish p50/p99.
The drive's heartbeat_timeout is long, so its silence during the run is not a loss.

Two transports, as in can.py: the `virtual` bus, and slcan on a pty (the simulator's slcan adapter,
tools/sim/slcan.py, bridges the pty to its virtual bus for the boot; the run's TPDOs are then written by a
sender process as slcan lines straight into the pty's master end). Each TPDO's velocity is its sequence
number (in increments/s), so a publish is paired with its frame by content; the TPDOs of one wake-up are
folded into one publish (canio.BatchSink), and a frame is delivered by the first publish carrying it or a
later one (can.py `paired`).

Run: `python -m tools.bench.canopen [--quick]` (standalone; the suite's `--only canopen` once registered).
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from gatewayd.codecs.cia402 import from_counts
from gatewayd.config import load
from gatewayd.drivers.canio import CanLink
from gatewayd.drivers.canopen_bus import CanopenNetwork
from gatewayd.drivers.cia402 import canopen_network
from gatewayd.model import Bus, CanopenBus
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import Layout
from gatewayd.shm.segment import Segment as ShmSegment
from tools.bench.can import BURST, FULL, QUICK, TRANSPORTS, WARM, Plan, Run, rate_figures, sender_for, summarize
from tools.bench.common import Figure, Stat, standalone, suffix, until
from tools.sim.cia402 import SimDrives
from tools.sim.slcan import SlcanBridge

NODE = 2
TPDO1 = 0x180 + NODE
ENABLED = 0x0627  # statusword: operation enabled, voltage enabled, remote, target reached

MAP = """\
buses:
  bench: {{kind: canopen, interface: {interface}, channel: {channel}, bitrate: 1000000, timeout: 500ms}}
devices:
  {device}:
    bus: bench
    profile: cia402_drive
    node: {node}
    gear_ratio: 20
    encoder_cpr: 4096
    heartbeat_timeout: 60s
    stale_after: 5s
"""


MAKER = "tools.bench.canopen:payloads"
STEP = from_counts(1, 4096, 20.0)  # rad/s of one increment/s at the wheel (the map's encoder and gear)


def payloads(count: int, seed: int = 1, first: int = 0) -> list[bytes]:
    """TPDO1 payloads: operation enabled and the sequence number (`first` + n) as velocity (increments/s),
    negated on odd `seed`s so runs differ."""
    sign = -1 if seed % 2 else 1
    return [struct.pack("<Hi", ENABLED, sign * (first + n)) for n in range(count)]


def seq_of(velocity: object) -> int | None:
    """The sequence number a published velocity carries."""
    return abs(round(velocity / STEP)) if isinstance(velocity, float) else None


async def gatewayd_run(plan: Plan, tmp: Path, burst: int = 1, hot: bool = False, transport: str = "virtual"
                       ) -> Run:
    """Boot the drive through the real runtime, silence the simulator, pace TPDOs; see the module docstring.

    `hot`: no sender; frames are handed to canio's `deliver` on the loop itself, back to back (gatewayd's own
    part of the path: dispatch, decode, state, publish, pack, shm)."""
    sfx = suffix()
    device = f"drv_{sfx}"
    segment_name = f"{device}_state"
    channel = f"bench_canopen_{sfx}"
    bridge = SlcanBridge(tmp / f"slcan_{sfx}", can.Bus(interface="virtual", channel=channel)) \
        if transport == "slcan" else None
    path = tmp / f"{sfx}.yaml"
    path.write_text(MAP.format(interface=transport, channel=bridge.link if bridge else channel, device=device,
                               node=NODE))
    config = load(path)
    published: list[int] = []
    contents: list[bytes] = []  # the segment's bytes at each publish: decoded after the run, paired by content
    layouts: list[Layout] = []

    def observe(segment: ShmSegment) -> None:
        if segment.name == segment_name and (not contents or segment.data is not contents[-1]):
            published.append(time.monotonic_ns())
            contents.append(segment.data)
            if not layouts:
                layouts.append(segment.layout)

    def seq(data: bytes) -> int | None:
        return seq_of(layouts[0].unpack(data).get("velocity"))

    sim = SimDrives(channel, [NODE])
    sim.start()
    if bridge is not None:
        bridge.start()
    buses: list[CanopenNetwork] = []
    gateway = Gateway(config, sample_bus_factory=lambda bus: _made(buses, bus), observer=observe)
    await gateway.start()
    try:
        await until(_booted(gateway, device), 10.0, "the drive to boot")
        await sim.stop()  # from now on only the sender's TPDOs are on the bus
        if hot:
            return _hot_path(buses[0], plan, published)
        target: str | int = bridge.master if bridge is not None else channel
        warm = sender_for(transport, target, TPDO1, 200, seed=2, first=WARM, maker=MAKER)
        await asyncio.to_thread(warm.prepare)
        warm.start()
        await asyncio.to_thread(warm.join)
        warm.close()
        await until(_carries(contents, seq, WARM + 199), 10.0, "the warm-up frames")
        published.clear()
        contents.clear()
        link: CanLink = buses[0].link
        in0, folded0 = link.frames_in, link.coalesced
        sender = sender_for(transport, target, TPDO1, plan.frames, burst=burst, maker=MAKER)
        await asyncio.to_thread(sender.prepare)
        cpu0 = time.process_time_ns()
        wall0 = time.perf_counter()
        sender.start()
        await asyncio.to_thread(sender.join)
        with contextlib.suppress(RuntimeError):  # what never arrived is counted as lost below
            await until(_carries(contents, seq, plan.frames - 1), 5.0, "every frame in the segment")
        wall = time.perf_counter() - wall0
        cpu = time.process_time_ns() - cpu0 - sender.cpu_ns
        sender.close()
        return summarize(plan.frames, sender.sent_ns, published, [seq(d) for d in contents], cpu, wall,
                         link.frames_in - in0, link.coalesced - folded0)
    finally:
        await gateway.stop()
        with contextlib.suppress(Exception):  # already stopped after the boot, normally
            await sim.stop()
        if bridge is not None:
            bridge.stop()
            bridge.bus.shutdown()
        for _, segment in config.segments():
            unlink(segment.name)


def _carries(contents: list[bytes], seq: Any, last: int) -> Any:
    """An `until` condition: the segment's last publishes carry the TPDO of sequence `last` or a later one."""

    async def check() -> bool:
        return any(s is not None and s >= last for s in map(seq, contents[-3:]))

    return check


def _made(buses: list[CanopenNetwork], bus: Bus) -> CanopenNetwork:
    assert isinstance(bus, CanopenBus)
    buses.append(canopen_network(bus))
    return buses[-1]


def _hot_path(net: CanopenNetwork, plan: Plan, published: list[int]) -> Run:
    msgs = [can.Message(arbitration_id=TPDO1, data=p, is_extended_id=False) for p in payloads(plan.frames)]
    published.clear()
    deliver = net.link.deliver
    cpu0 = time.thread_time_ns()
    wall0 = time.perf_counter()
    for msg in msgs:
        deliver(msg)
    wall = time.perf_counter() - wall0
    cpu = time.thread_time_ns() - cpu0
    return Run(rate=len(msgs) / wall, lost=len(msgs) - len(published), cpu_us=cpu / 1e3 / len(msgs),
               cpu_share=cpu / 1e9 / wall, p50_ms=float("nan"), p99_ms=float("nan"))


def _booted(gateway: Gateway, device: str) -> Any:
    async def check() -> bool:
        driver = gateway.status()["devices"][device].get("driver", {})
        return bool(driver.get("drives", {}).get("drive", {}).get("booted"))

    return check


def _at_least(items: list[int], count: int) -> Any:
    async def check() -> bool:
        return len(items) >= count

    return check


async def run(quick: bool) -> list[Figure]:
    """Repetitions of the paced and the burst run, interleaved."""
    plan = QUICK if quick else FULL
    runs: dict[tuple[str, int], list[Run]] = {}
    hot: list[Run] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-canopen-") as tmp:
        for _ in range(plan.reps):
            for transport in TRANSPORTS:
                for burst in (1, BURST):
                    runs.setdefault((transport, burst), []).append(
                        await gatewayd_run(plan, Path(tmp), burst=burst, transport=transport))
            hot.append(await gatewayd_run(plan, Path(tmp), hot=True))
    figs: list[Figure] = []
    for transport in TRANSPORTS:
        where = "virtual bus in-process" if transport == "virtual" else "slcan lines into the sim adapter's pty"
        setup = f"{where}, {plan.frames} TPDOs x {plan.reps}, statusword + velocity 6 B"
        figs += rate_figures("canopen", "TPDOs", setup, runs[transport, 1], runs[transport, BURST],
                             transport=transport)
    figs.append(Figure("canopen", "hot path: deliver -> segment", "µs/TPDO", Stat.of([r.cpu_us for r in hot]),
                       note=f"{sum(r.lost for r in hot)} lost; dispatch, decode, publish, pack, shm; on the loop"))
    return figs


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.bench.canopen [--quick]`: this benchmark alone, as a table."""
    return standalone(run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
