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

Each gatewayd run is made twice, on two transports: the `virtual` bus (python-can's queue and reader thread;
it stands in for socketcan, whose descriptor the loop would read itself) and **slcan on a pty**, the path a
real USB adapter takes: a sender thread writes the frames as slcan ASCII lines into the pty's master end, one
`os.write` per frame, and gatewayd's CAN link reads the slave end (canio's own slcan reader).

Pairing is by content, never by position: each frame carries its sequence number (ChargerStatus'
OutputVoltage raw value, the other bytes random), so every publish names the last frame it carries. The frames
of one wake-up are folded into one publish (canio.BatchSink): a frame is delivered by the first publish that
carries it or a later frame of the stream, and its latency is that publish's time minus its own send time.
Lost = frames sent that no publish covered, or that the link did not count in (whichever is more).
Run: `python -m tools.bench --only can`.
"""

from __future__ import annotations

import array
import asyncio
import contextlib
import importlib
import os
import random
import select
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from gatewayd.codecs import pdo, slcan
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
  bench: {{kind: can, interface: {interface}, channel: {channel}, bitrate: 1000000}}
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
    publishes: int = 0
    coalesced: int = 0


def payloads(count: int, seed: int = 1, first: int = 0) -> list[bytes]:
    """ChargerStatus payloads carrying their sequence number (`first` + n, 16 bits) in OutputVoltage's raw
    value, the other bytes random (every bit pattern decodes: no multiplexer)."""
    rng = random.Random(seed)
    return [((first + n) & 0xFFFF).to_bytes(2, "little") + rng.randbytes(6) for n in range(count)]


def seq_of(published: dict[str, object]) -> int | None:
    """The sequence number a published ChargerStatus sample carries (OutputVoltage, 0.1 V a step)."""
    volts = published.get("OutputVoltage")
    return round(volts * 10) if isinstance(volts, float) else None


def paired(sent_ns: list[int], seqs: list[int | None], at_ns: list[int], first: int = 0) -> list[float]:
    """Latencies (ms) of every frame delivered: frame k (sequence `first` + k) is delivered by the first publish
    carrying it or a later frame; a publish carrying nothing of the run (a quality change) delivers nothing."""
    out: list[float] = []
    done = 0  # frames [0, done) are delivered
    for seq, at in zip(seqs, at_ns, strict=True):
        if seq is None or not 0 <= seq - first < len(sent_ns):
            continue
        upto = seq - first + 1
        out.extend((at - sent_ns[k]) / 1e6 for k in range(done, upto))
        done = max(done, upto)
    return out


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

    def prepare(self) -> None:
        """Nothing to do before the window (a thread starts at once)."""

    def close(self) -> None:
        self.bus.shutdown()


class SlcanSender:
    """The same pacing as `Sender`, in a process of its own (as an adapter is a device of its own: its CPU and
    GIL are not gatewayd's), the frames written as slcan lines into a pty's master end, one `os.write` each.
    `start`/`join` as a thread; `sent_ns` (CLOCK_MONOTONIC, shared by processes) once joined."""

    def __init__(self, master: int, frame_id: int, count: int, seed: int, first: int, burst: int = 1,
                 maker: str = "tools.bench.can:payloads") -> None:
        self.args = [str(a) for a in (master, frame_id, count, seed, first, RATE, burst, maker)]
        self.master = master
        self.sent_ns: list[int] = []
        self.cpu_ns = 0  # not in this process
        self._proc: subprocess.Popen[bytes] | None = None

    def prepare(self) -> None:
        """Start the process and wait until it is ready to send (outside the measured window)."""
        self._proc = subprocess.Popen([sys.executable, "-m", "tools.bench.can", "--slcan-sender", *self.args],
                                      cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      pass_fds=[self.master])
        assert self._proc.stdout is not None
        if self._proc.stdout.read(1) != b"R":
            raise RuntimeError("the slcan sender process did not start")

    def start(self) -> None:
        """Go."""
        assert self._proc is not None and self._proc.stdin is not None
        self._proc.stdin.write(b"G")
        self._proc.stdin.close()

    def join(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        out = self._proc.stdout.read()
        self._proc.wait(timeout=120)
        self.sent_ns = list(array.array("q", out))

    def close(self) -> None:
        """The process has exited once joined."""


def write_all(fd: int, data: bytes) -> None:
    """All of `data` into `fd`, waiting for room when it is non-blocking (bounded: 10 s of a full pty)."""
    for _ in range(10_000):
        try:
            data = data[os.write(fd, data) :]
        except BlockingIOError:
            select.select([], [fd], [], 0.001)
        if not data:
            return
    raise TimeoutError("the pty stayed full")


def slcan_sender_main(args: list[str]) -> int:
    """The sender process: pace the frames into the fd, then write their send times (int64s) to stdout."""
    master, frame_id, count, seed, first = (int(a) for a in args[:5])
    rate, burst = float(args[5]), int(args[6])
    module, _, name = args[7].partition(":")
    make = getattr(importlib.import_module(module), name)
    lines = [slcan.encode(frame_id, payload) for payload in make(count, seed, first)]
    sent = array.array("q")
    write, now = os.write, time.monotonic_ns
    sys.stdout.buffer.write(b"R")
    sys.stdout.buffer.flush()
    sys.stdin.buffer.read(1)
    due = time.perf_counter()
    step = burst / rate
    for at in range(0, len(lines), burst):
        wait = due - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        for line in lines[at : at + burst]:
            try:
                write(master, line)
            except BlockingIOError:  # the bridge's master is non-blocking: wait for room, never drop
                select.select([], [master], [], 1.0)
                write_all(master, line)
            sent.append(now())
        due += step
    sys.stdout.buffer.write(sent.tobytes())
    return 0


class Pty:
    """A pty pair standing in for a USB slcan adapter: gatewayd opens `path` (the slave end); the master end is
    the adapter. The master's input (gatewayd's set-up commands) is drained on the loop."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        self.path = os.ttyname(self._slave)
        os.set_blocking(self.master, True)

    def start(self) -> None:
        asyncio.get_running_loop().add_reader(self.master, self._drain)

    def _drain(self) -> None:
        with contextlib.suppress(OSError):
            os.read(self.master, 4096)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, ValueError):
            asyncio.get_running_loop().remove_reader(self.master)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def sender_for(transport: str, channel: str | int, frame_id: int, count: int, seed: int = 1, first: int = 0,
               burst: int = 1, maker: str = "tools.bench.can:payloads") -> Sender | SlcanSender:
    """The paced sender of a transport: a python-can virtual bus (channel name) or a pty master (fd); the
    payloads `maker(count, seed, first)` ("module:function"; a sender process imports it itself)."""
    if transport == "slcan":
        assert isinstance(channel, int)
        return SlcanSender(channel, frame_id, count, seed, first, burst, maker)
    assert isinstance(channel, str)
    module, _, name = maker.partition(":")
    data = getattr(importlib.import_module(module), name)(count, seed, first)
    return Sender(channel, frame_id, data, RATE, burst)


BURST = 74  # frames per burst: 10 ms of a saturated bus
TRANSPORTS = ("virtual", "slcan")
SETUPS = {"virtual": "virtual bus in-process", "slcan": "slcan lines into a pty, canio's slcan reader"}


WARM = 60_000  # the warm-up frames' first sequence number (a run's are 0 .. frames - 1)


async def gatewayd_run(plan: Plan, tmp: Path, burst: int = 1, hot: bool = False, transport: str = "virtual"
                       ) -> Run:
    """The real runtime on a virtual channel or an slcan pty, frames paced one by one or in bursts; see the
    module docstring.

    `hot`: no sender; frames are handed to canio's `deliver` on the loop itself, back to back (the part of
    the path that is gatewayd's own: dispatch, decode, publish, pack, shm)."""
    sfx = suffix()
    segment_name = f"can_{sfx}"
    pty = Pty() if transport == "slcan" else None
    channel: str | int = pty.master if pty is not None else f"bench_can_{sfx}"
    shutil.copy(DBC, tmp / "charger.dbc")
    path = tmp / f"{sfx}.yaml"
    path.write_text(MAP.format(interface=transport, channel=pty.path if pty else channel, segment=segment_name))
    config = load(path)
    published: list[int] = []
    contents: list[bytes] = []  # the segment's bytes at each publish: decoded after the run, paired by content
    layouts: list[Any] = []

    def observe(segment: ShmSegment) -> None:
        if segment.name == segment_name and (not contents or segment.data is not contents[-1]):
            published.append(time.monotonic_ns())
            contents.append(segment.data)
            if not layouts:
                layouts.append(segment.layout)

    def seqs() -> list[int | None]:
        return [seq_of(layouts[0].unpack(data)) for data in contents] if layouts else []

    buses: list[DbcBus] = []
    if pty is not None:
        pty.start()
    gateway = Gateway(config, sample_bus_factory=lambda bus: _made(buses, bus), observer=observe)
    await gateway.start()
    frame_id = compile_message(_message("ChargerStatus")).frame_id
    try:
        await until(_started(gateway), 10.0, "the DBC device to start")
        if hot:
            return _hot_path(buses[0], frame_id, plan, published)
        warm = sender_for(transport, channel, frame_id, 200, seed=2, first=WARM)
        await asyncio.to_thread(warm.prepare)
        warm.start()
        await asyncio.to_thread(warm.join)
        warm.close()
        await until(_carries(contents, layouts, WARM + 199), 10.0, "the warm-up frames")
        published.clear()
        contents.clear()
        link = buses[0].link
        in0, folded0 = link.frames_in, link.coalesced
        sender = sender_for(transport, channel, frame_id, plan.frames, burst=burst)
        await asyncio.to_thread(sender.prepare)
        cpu0 = time.process_time_ns()
        wall0 = time.perf_counter()
        sender.start()
        await asyncio.to_thread(sender.join)
        with contextlib.suppress(RuntimeError):  # what never arrived is counted as lost below
            await until(_carries(contents, layouts, plan.frames - 1), 5.0, "every frame in the segment")
        wall = time.perf_counter() - wall0
        cpu = time.process_time_ns() - cpu0 - sender.cpu_ns
        sender.close()
        return summarize(plan.frames, sender.sent_ns, published, seqs(), cpu, wall, link.frames_in - in0,
                         link.coalesced - folded0)
    finally:
        await gateway.stop()
        unlink(segment_name)
        if pty is not None:
            pty.close()


def summarize(frames: int, sent_ns: list[int], published: list[int], seqs: list[int | None], cpu: int,
              wall: float, counted_in: int, coalesced: int) -> Run:
    """One repetition's figures from the publishes paired by content (see `paired`)."""
    latencies = sorted(paired(sent_ns, seqs, published))
    delivered = min(len(latencies), counted_in)
    span = (max(published) - min(sent_ns)) / 1e9 if published and sent_ns else wall  # first send -> last publish
    return Run(
        rate=delivered / span if span > 0 else 0.0,
        lost=frames - delivered,
        cpu_us=cpu / 1e3 / max(1, delivered),
        cpu_share=cpu / 1e9 / max(span, 1e-9),
        p50_ms=statistics.median(latencies) if latencies else float("nan"),
        p99_ms=latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))] if latencies else float("nan"),
        publishes=len(published),
        coalesced=coalesced,
    )


def _carries(contents: list[bytes], layouts: list[Any], seq: int) -> Callable[[], Any]:
    """An `until` condition: the segment's last publishes carry the frame of sequence `seq` or a later one."""

    async def check() -> bool:
        tail = [seq_of(layouts[0].unpack(data)) for data in contents[-3:]] if layouts else []
        return any(s is not None and s >= seq for s in tail)

    return check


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
                 bare: tuple[Stat, list[float]] | None = None, transport: str = "virtual") -> list[Figure]:
    """The throughput, CPU and latency figures of the paced and the burst runs (DBC frames or TPDOs); with
    `bare` (its Stat and per-repetition values), CPU per frame as a ratio to the bare python-can loop."""
    per_frame = 1e6 * CPU_TARGET / RATE
    unit = "frame" if what == "frames" else what.rstrip("s")
    figs: list[Figure] = []
    for label, runs in ((f"{transport} paced", paced), (f"{transport} 10 ms bursts", bursts)):
        lost = sum(r.lost for r in runs)
        folded = f"{sum(r.publishes for r in runs)} publishes, {sum(r.coalesced for r in runs)} coalesced"
        rate = Stat.of([r.rate for r in runs])
        cpu_us = Stat.of([r.cpu_us for r in runs])
        share = Stat.of([100 * r.cpu_share for r in runs])
        p99 = Stat.of([r.p99_ms for r in runs])
        baseline = ratio = None
        if bare is not None:
            baseline, ratio = bare[0], Stat.of([r.cpu_us / b for r, b in zip(runs, bare[1], strict=True)])
        figs += [
            Figure(bench, f"{label}: {what} into the segment", "frames/s", rate, target=f">= {RATE:.0f}, none lost",
                   met=rate.median >= RATE * 0.98 and lost == 0, note=f"{lost} lost, {folded}; {setup}"),
            Figure(bench, f"{label}: CPU per {unit} (all-in)", "µs", cpu_us, baseline,
                   "bare python-can recv loop" if bare is not None else "", ratio, f"<= {per_frame:.0f} µs",
                   cpu_us.median <= per_frame),
            Figure(bench, f"{label}: CPU at 7,400 {what}/s", "% of a core", share,
                   target=f"< {100 * CPU_TARGET:.0f} %", met=share.median < 100 * CPU_TARGET),
            Figure(bench, f"{label}: latency p50", "ms", Stat.of([r.p50_ms for r in runs]),
                   note="bus.send returned -> shm published"),
            Figure(bench, f"{label}: latency p99", "ms", p99, target=f"< {P99_TARGET_MS:g} ms",
                   met=p99.median < P99_TARGET_MS, note="per frame delivered, paired by content"),
        ]
    return figs


async def run(quick: bool) -> list[Figure]:
    """Repetitions of the gatewayd path (paced, bursts, hot path) and the bare loop, interleaved; decoders."""
    plan = QUICK if quick else FULL
    runs: dict[tuple[str, int], list[Run]] = {}
    hot: list[Run] = []
    bare: list[float] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-can-") as tmp:
        for _ in range(plan.reps):
            for transport in TRANSPORTS:
                for burst in (1, BURST):
                    runs.setdefault((transport, burst), []).append(
                        await gatewayd_run(plan, Path(tmp), burst=burst, transport=transport))
            hot.append(await gatewayd_run(plan, Path(tmp), hot=True))
            bare.append(await asyncio.to_thread(bare_run, plan))
    costs = await asyncio.to_thread(decode_costs, plan)
    bare_stat = Stat.of(bare)
    figs: list[Figure] = []
    for transport in TRANSPORTS:
        setup = f"{SETUPS[transport]}, {plan.frames} frames x {plan.reps}, ChargerStatus 8 B / 7 signals"
        figs += rate_figures("can", "frames", setup, runs[transport, 1], runs[transport, BURST],
                             (bare_stat, bare) if transport == "virtual" else None, transport)
    figs.append(Figure("can", "hot path: deliver -> segment", "µs/frame", Stat.of([r.cpu_us for r in hot]),
                       note=f"{sum(r.lost for r in hot)} lost; dispatch, decode, publish, pack, shm; on the loop"))
    figs.append(Figure("can", "bare python-can recv loop", "µs/frame", bare_stat, note="thread CPU, same pacing"))
    for name, cost in costs.items():
        what = "TPDO of 2 x INTEGER32" if "PDO" in name or "canopen" in name else "ChargerStatus, 7 signals"
        figs.append(Figure("can", f"decode: {name}", "µs/frame", Stat.of([cost]), note=what))
    return figs


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.bench.can [--quick]`: this benchmark alone, as a table (`--slcan-sender ...`: the
    sender process of the slcan runs)."""
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["--slcan-sender"]:
        return slcan_sender_main(args[1:])
    return standalone(run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
