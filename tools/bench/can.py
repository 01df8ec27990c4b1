"""Raw CAN into segments: frames per second, CPU per frame and arrival-to-segment latency of gatewayd's DBC path.

A saturated 1 Mbit/s bus carries about 7,400 8-byte frames a second. Each repetition, in this process:

1. gatewayd: the real runtime (`Gateway` on a map with one DBC device: a to_ros segment of ChargerStatus, 8
   bytes, 7 signals, tests/data/charger.dbc) on a python-can `virtual` channel; a sender thread on the same
   channel paces ChargerStatus frames at 7,400 a second (each frame's due time on a fixed grid, catching up
   when the thread wakes late). Every frame goes through python-can, canio's Notifier hand-over to the loop,
   the generated decoder, `Sink.publish`, pack and the shm publish. Measured: the rate frames reached the
   segment, how many were lost (frames sent minus segment publishes, and the driver's count), CPU of the
   process minus the sender thread's own (all of gatewayd's threads: the loop and python-can's reader), per
   frame and as a share of one core over the window, and latency from `bus.send` returning to the segment's
   publish (the shm observer), p50/p99.
2. Baseline: a bare python-can receive loop (`bus.recv()` in a thread) on the same channel and pacing; its
   thread's CPU per frame.
3. Decoding alone, per frame, on the same payloads: gatewayd's generated DBC decoder, cantools'
   `Message.decode`, canopen's generic variables (`PdoMap.on_message` then `.raw` of each mapped variable, a
   CiA 402 TPDO of position and velocity actual), and gatewayd's precompiled PDO layout (gatewayd/codecs/pdo.py)
   on that TPDO.

The virtual bus stands in for socketcan: python-can delivers its frames through a queue and a reader thread,
where socketcan has a descriptor the loop reads itself (cheaper). Run: `python -m tools.bench --only can`.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import shutil
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from gatewayd.codecs import pdo
from gatewayd.codecs.dbc import compile_message
from gatewayd.config import load
from gatewayd.drivers.can_dbc import DbcBus
from gatewayd.model import Bus, CanBus
from gatewayd.runtime.gateway import Gateway
from gatewayd.shm.client import unlink
from gatewayd.shm.segment import Segment as ShmSegment
from tools.bench.common import REPO, Figure, Stat, standalone, suffix, until

DBC = REPO / "tests" / "data" / "charger.dbc"
EDS = REPO / "gatewayd" / "data" / "drives" / "servo.eds"
RATE = 7400.0  # frames/s: a saturated 1 Mbit/s bus of 8-byte frames, worst-case stuffing
CPU_TARGET = 0.25  # of one core, all-in
P99_TARGET_MS = 2.0

MAP = """\
buses:
  bench: {{kind: can, interface: virtual, channel: {channel}}}
devices:
  charger:
    bus: bench
    dbc: charger.dbc
    poll: 100ms
    segments:
      {segment}: {{direction: to_ros, messages: [ChargerStatus], stale_after: 2s}}
"""


@dataclass(frozen=True, slots=True)
class Plan:
    """Frames per repetition, repetitions, decode-only iterations."""

    frames: int
    reps: int
    iterations: int


FULL = Plan(frames=37_000, reps=5, iterations=50_000)  # 5 s of a saturated bus per repetition
QUICK = Plan(frames=400, reps=1, iterations=500)


@dataclass(frozen=True, slots=True)
class Run:
    """One repetition of the gatewayd path."""

    rate: float
    lost: int
    cpu_us: float
    cpu_share: float
    p50_ms: float
    p99_ms: float


def payloads(count: int, seed: int = 1) -> list[bytes]:
    """Random ChargerStatus payloads (every bit pattern decodes: no multiplexer)."""
    rng = random.Random(seed)
    return [rng.randbytes(8) for _ in range(count)]


class Sender(threading.Thread):
    """Sends `frames` at `rate` on a fixed grid, one frame per slot or `burst` frames every `burst / rate`
    seconds; records when each `send` returned, and its own CPU time."""

    def __init__(self, channel: str, frame_id: int, data: list[bytes], rate: float, burst: int = 1) -> None:
        super().__init__(name="bench-sender", daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frame_id = frame_id
        self.data = data
        self.rate = rate
        self.burst = burst
        self.sent_ns: list[int] = []
        self.cpu_ns = 0

    def run(self) -> None:
        cpu0 = time.thread_time_ns()
        due = time.perf_counter()
        step = self.burst / self.rate
        send, sent = self.bus.send, self.sent_ns
        for first in range(0, len(self.data), self.burst):
            wait = due - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            for payload in self.data[first : first + self.burst]:
                send(can.Message(arbitration_id=self.frame_id, data=payload, is_extended_id=False))
                sent.append(time.monotonic_ns())
            due += step
        self.cpu_ns = time.thread_time_ns() - cpu0

    def close(self) -> None:
        self.bus.shutdown()


BURST = 74  # frames per burst: 10 ms of a saturated bus


async def gatewayd_run(plan: Plan, tmp: Path, burst: int = 1, hot: bool = False) -> Run:
    """The real runtime on a virtual channel, frames paced one by one or in bursts; see the module docstring.

    `hot`: no sender; frames are handed to canio's `deliver` on the loop itself, back to back (the part of
    the path that is gatewayd's own: dispatch, decode, publish, pack, shm)."""
    sfx = suffix()
    segment_name = f"can_{sfx}"
    channel = f"bench_can_{sfx}"
    shutil.copy(DBC, tmp / "charger.dbc")
    path = tmp / f"{sfx}.yaml"
    path.write_text(MAP.format(channel=channel, segment=segment_name))
    config = load(path)
    published: list[int] = []
    last_seq = [0]

    def observe(segment: ShmSegment) -> None:
        # Publishes only (the sequence advanced): a quality change also calls the observer, and would shift the
        # pairing of publishes with sends below by one.
        if segment.name == segment_name and segment.seq != last_seq[0]:
            last_seq[0] = segment.seq
            published.append(time.monotonic_ns())

    buses: list[DbcBus] = []
    gateway = Gateway(config, sample_bus_factory=lambda bus: _made(buses, bus), observer=observe)
    await gateway.start()
    frame_id = compile_message(_message("ChargerStatus")).frame_id
    try:
        await until(_started(gateway), 10.0, "the DBC device to start")
        if hot:
            return _hot_path(buses[0], frame_id, plan, published)
        warm = Sender(channel, frame_id, payloads(200, seed=2), RATE)
        warm.start()
        await asyncio.to_thread(warm.join)
        warm.close()
        await until(_at_least(published, 200), 10.0, "the warm-up frames")
        published.clear()
        sender = Sender(channel, frame_id, payloads(plan.frames), RATE, burst)
        cpu0 = time.process_time_ns()
        wall0 = time.perf_counter()
        sender.start()
        await asyncio.to_thread(sender.join)
        with contextlib.suppress(RuntimeError):  # what never arrived is counted as lost below
            await until(_at_least(published, plan.frames), 5.0, "every frame in the segment")
        wall = time.perf_counter() - wall0
        cpu = time.process_time_ns() - cpu0 - sender.cpu_ns
        sender.close()
        lost = plan.frames - len(published)
        latencies = sorted((p - s) / 1e6 for p, s in zip(published, sender.sent_ns, strict=False))
        return Run(
            rate=len(published) / (max(published) - min(sender.sent_ns)) * 1e9 if published else 0.0,
            lost=lost,
            cpu_us=cpu / 1e3 / max(1, len(published)),
            cpu_share=cpu / 1e9 / wall,
            p50_ms=statistics.median(latencies) if latencies else float("nan"),
            p99_ms=latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))] if latencies else float("nan"),
        )
    finally:
        await gateway.stop()
        unlink(segment_name)


def _made(buses: list[DbcBus], bus: Bus) -> DbcBus:
    assert isinstance(bus, CanBus)
    buses.append(DbcBus(bus))
    return buses[-1]


def _started(gateway: Gateway) -> Callable[[], Any]:
    """An `until` condition: the device's driver is started (it then receives)."""

    async def check() -> bool:
        return "driver" in gateway.status()["devices"]["charger"]

    return check


def _at_least(items: list[int], count: int) -> Callable[[], Any]:
    async def check() -> bool:
        return len(items) >= count

    return check


def _hot_path(bus: DbcBus, frame_id: int, plan: Plan, published: list[int]) -> Run:
    msgs = [can.Message(arbitration_id=frame_id, data=p, is_extended_id=False) for p in payloads(plan.frames)]
    published.clear()
    deliver = bus.link.deliver
    cpu0 = time.thread_time_ns()
    wall0 = time.perf_counter()
    for msg in msgs:
        deliver(msg)
    wall = time.perf_counter() - wall0
    cpu = time.thread_time_ns() - cpu0
    return Run(rate=len(msgs) / wall, lost=len(msgs) - len(published), cpu_us=cpu / 1e3 / len(msgs),
               cpu_share=cpu / 1e9 / wall, p50_ms=float("nan"), p99_ms=float("nan"))


def bare_run(plan: Plan) -> float:
    """CPU µs per frame of a thread doing nothing but `bus.recv()` on the same channel and pacing."""
    channel = f"bench_bare_{suffix()}"
    receiver = can.Bus(interface="virtual", channel=channel)
    cpu: list[int] = []

    def receive() -> None:
        cpu0 = time.thread_time_ns()
        got = 0
        while got < plan.frames and receiver.recv(timeout=2.0) is not None:
            got += 1
        cpu.append(time.thread_time_ns() - cpu0)

    thread = threading.Thread(target=receive, name="bench-bare", daemon=True)
    thread.start()
    sender = Sender(channel, 0x620, payloads(plan.frames), RATE)
    sender.start()
    sender.join()
    thread.join(10)
    sender.close()
    receiver.shutdown()
    return cpu[0] / 1e3 / plan.frames


def _message(name: str) -> Any:
    import cantools

    return cantools.database.load_file(str(DBC), database_format="dbc").get_message_by_name(name)


def decode_costs(plan: Plan) -> dict[str, float]:
    """µs per frame of each decoder over the same payloads (see the module docstring)."""
    import canopen

    data = payloads(min(plan.iterations, 5000))
    message = _message("ChargerStatus")
    fast = compile_message(message).decode
    node = canopen.RemoteNode(2, str(EDS))
    tpdo = node.tpdo[2]
    tpdo.clear()
    tpdo.add_variable(0x6064)
    tpdo.add_variable(0x606C)
    tpdo.cob_id = 0x282
    variables = list(tpdo.map)
    layout = pdo.Layout([pdo.entry(0x6064, 0, 0x04), pdo.entry(0x606C, 0, 0x04)])

    def canopen_raw(payload: bytes) -> list[Any]:
        tpdo.on_message(0x282, payload, 0.0)
        return [v.raw for v in variables]

    steps: dict[str, Callable[[bytes], object]] = {
        "gatewayd DBC decoder": fast,
        "cantools Message.decode": lambda payload: message.decode(payload, decode_choices=False),
        "canopen PdoMap .raw": canopen_raw,
        "gatewayd PDO layout": layout.decode,
    }
    out: dict[str, float] = {}
    for name, step in steps.items():
        n = 0
        start = time.perf_counter()
        while n < plan.iterations:
            for payload in data:
                step(payload)
            n += len(data)
        out[name] = (time.perf_counter() - start) * 1e6 / n
    return out


def rate_figures(bench: str, what: str, setup: str, paced: list[Run], bursts: list[Run],
                 bare: tuple[Stat, list[float]] | None = None) -> list[Figure]:
    """The throughput, CPU and latency figures of the paced and the burst runs (DBC frames or TPDOs); with
    `bare` (its Stat and per-repetition values), CPU per frame as a ratio to the bare python-can loop."""
    per_frame = 1e6 * CPU_TARGET / RATE
    unit = "frame" if what == "frames" else what.rstrip("s")
    figs: list[Figure] = []
    for label, runs in (("paced", paced), ("10 ms bursts", bursts)):
        lost = sum(r.lost for r in runs)
        rate = Stat.of([r.rate for r in runs])
        cpu_us = Stat.of([r.cpu_us for r in runs])
        share = Stat.of([100 * r.cpu_share for r in runs])
        p99 = Stat.of([r.p99_ms for r in runs])
        baseline = ratio = None
        if bare is not None:
            baseline, ratio = bare[0], Stat.of([r.cpu_us / b for r, b in zip(runs, bare[1], strict=True)])
        figs += [
            Figure(bench, f"{label}: {what} into the segment", "frames/s", rate, target=f">= {RATE:.0f}, none lost",
                   met=rate.median >= RATE * 0.98 and lost == 0, note=f"{lost} lost; {setup}"),
            Figure(bench, f"{label}: CPU per {unit} (all-in)", "µs", cpu_us, baseline,
                   "bare python-can recv loop" if bare is not None else "", ratio, f"<= {per_frame:.0f} µs",
                   cpu_us.median <= per_frame),
            Figure(bench, f"{label}: CPU at 7,400 {what}/s", "% of a core", share,
                   target=f"< {100 * CPU_TARGET:.0f} %", met=share.median < 100 * CPU_TARGET),
            Figure(bench, f"{label}: latency p50", "ms", Stat.of([r.p50_ms for r in runs]),
                   note="bus.send returned -> shm published"),
            Figure(bench, f"{label}: latency p99", "ms", p99, target=f"< {P99_TARGET_MS:g} ms",
                   met=p99.median < P99_TARGET_MS),
        ]
    return figs


async def run(quick: bool) -> list[Figure]:
    """Repetitions of the gatewayd path (paced, bursts, hot path) and the bare loop, interleaved; decoders."""
    plan = QUICK if quick else FULL
    paced: list[Run] = []
    bursts: list[Run] = []
    hot: list[Run] = []
    bare: list[float] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-can-") as tmp:
        for _ in range(plan.reps):
            paced.append(await gatewayd_run(plan, Path(tmp)))
            bursts.append(await gatewayd_run(plan, Path(tmp), burst=BURST))
            hot.append(await gatewayd_run(plan, Path(tmp), hot=True))
            bare.append(await asyncio.to_thread(bare_run, plan))
    costs = await asyncio.to_thread(decode_costs, plan)
    bare_stat = Stat.of(bare)
    setup = f"virtual bus in-process, {plan.frames} frames x {plan.reps}, ChargerStatus 8 B / 7 signals"
    figs = rate_figures("can", "frames", setup, paced, bursts, (bare_stat, bare))
    figs.append(Figure("can", "hot path: deliver -> segment", "µs/frame", Stat.of([r.cpu_us for r in hot]),
                       note=f"{sum(r.lost for r in hot)} lost; dispatch, decode, publish, pack, shm; on the loop"))
    figs.append(Figure("can", "bare python-can recv loop", "µs/frame", bare_stat, note="thread CPU, same pacing"))
    for name, cost in costs.items():
        what = "TPDO of 2 x INTEGER32" if "PDO" in name or "canopen" in name else "ChargerStatus, 7 signals"
        figs.append(Figure("can", f"decode: {name}", "µs/frame", Stat.of([cost]), note=what))
    return figs


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.bench.can [--quick]`: this benchmark alone, as a table."""
    return standalone(run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
