"""Zenoh publishing: what the observer costs the poll loop (zenoh on vs off, router up vs gone) and samples/s.

The daemon's hot path for a to_ros segment is Segment.try_publish; with zenoh on it also calls the
publisher's observer, which notes the sample and wakes the publishing thread. That thread (CDR through rosbags,
attachment, zenoh put, the fleet value as JSON) competes with the loop for the GIL, so the figure that matters
is try_publish+observe timed on the loop's thread *while* the worker publishes to a router with a
subscriber, against try_publish with no observer measured in the same run (interleaved repetitions). Then the
same with the router gone (the session is open, zenoh retries in the background): a dead router must cost
the devices nothing more. Throughput: `segments` segments updated in a tight loop; samples/s the worker put
on the wire (latest value wins, so the rest is superseded) and samples/s a subscriber received.

Everything on 127.0.0.1, multicast scouting off; the router is an eclipse-zenoh session in router mode.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Callable

import zenoh

from gatewayd.config import loads
from gatewayd.model import Config, Quality, ShmSettings
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
from gatewayd.zenoh.publisher import ZenohPublisher
from tools.bench.common import Figure, Stat, ratios, suffix

SEGMENT = """\
      {name}:
        direction: to_ros
        fields:
          position: {{type: "ARRAY[0..5] OF REAL", from: {{input: 0, encoding: float32}}}}
          velocity: {{type: "ARRAY[0..5] OF REAL", from: {{input: 12, encoding: float32}}}}
          count:    {{type: UDINT, from: {{input: 24, encoding: uint32}}}}
        ros: {{type: std_msgs/Float64MultiArray}}
"""
MAP = """\
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: 1502}}
devices:
  cell:
    bus: plc
    unit_id: 1
    segments:
{segments}
zenoh:
  connect: [tcp/127.0.0.1:{port}]
  ros2: {{namespace: /bench, distro: jazzy}}
  fleet: {{robot: bench}}
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _router(port: int) -> zenoh.Session:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(cfg)


def _per_op_us(step: Callable[[], object], iterations: int, budget: float) -> float:
    done = 0
    start = time.perf_counter()
    while done < iterations and time.perf_counter() - start < budget:
        for _ in range(500):
            step()
        done += 500
    return (time.perf_counter() - start) * 1e6 / done


class _Rig:
    """Segments opened as the daemon opens them, a router with a subscriber, and the publisher."""

    def __init__(self, n: int) -> None:
        self.port = _port()
        self.names = [f"zen_{suffix()}" for _ in range(n)]
        text = MAP.format(segments="".join(SEGMENT.format(name=m) for m in self.names), port=self.port)
        self.config: Config = loads(text, "<zenoh bench>")
        self.router: zenoh.Session | None = _router(self.port)
        self.received = 0
        self._lock = threading.Lock()
        self.sub = self.router.declare_subscriber("0/bench/**", self._count)
        self.segments: list[Segment] = []
        for _, seg in self.config.segments():
            s = Segment(layout_of(seg), seg.direction, ShmSettings(mode=0o600))
            s.open()
            self.segments.append(s)
        self.publisher = ZenohPublisher(self.config)
        self.data = layout_of(self.config.devices[0].segments[0]).pack(
            {"position": (0.1,) * 6, "velocity": (0.0,) * 6, "count": 7})

    def _count(self, _: zenoh.Sample) -> None:
        with self._lock:
            self.received += 1

    def stop_router(self) -> None:
        if self.router is not None:
            self.sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub unannotated
            self.router.close()  # type: ignore[no-untyped-call]
            self.router = None

    def publish_step(self, observed: bool, all_segments: bool = False) -> Callable[[], object]:
        seg = self.segments[0]
        data, good, observe = self.data, Quality.GOOD, self.publisher.observe
        segments = self.segments
        if all_segments:
            def every() -> None:
                for s in segments:
                    s.try_publish(data, good, None)
                    if observed:
                        observe(s)
            return every

        def plain() -> None:
            seg.try_publish(data, good, None)

        def with_observer() -> None:
            seg.try_publish(data, good, None)
            observe(seg)

        return with_observer if observed else plain

    def close(self) -> None:
        for s in self.segments:
            s.close()
        for name in self.names:
            unlink(name)
        self.stop_router()


async def _paced(rig: _Rig, observed: bool, ticks: int, period: float) -> tuple[list[float], list[float]]:
    """A poll loop: every `period` s all segments publish. µs per update on the loop, and tick lateness (µs)."""
    step = rig.publish_step(observed, all_segments=True)
    per_update: list[float] = []
    late: list[float] = []
    loop = asyncio.get_running_loop()
    due = loop.time() + period
    for _ in range(ticks):
        await asyncio.sleep(max(0.0, due - loop.time()))
        late.append((loop.time() - due) * 1e6)
        t0 = time.perf_counter()
        step()
        per_update.append((time.perf_counter() - t0) * 1e6 / len(rig.segments))
        due += period
    return per_update, late


def _pct(xs: list[float], q: float) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


async def run(quick: bool) -> list[Figure]:
    """Observer cost with the router up and gone (baseline: no observer, same run), then samples/s."""
    reps, iterations, budget, window = (2, 2000, 0.5, 0.5) if quick else (7, 20_000, 2.0, 3.0)
    rig = _Rig(1 if quick else 20)
    try:
        await rig.publisher.start()
        await asyncio.to_thread(rig.publisher.connected.wait, 10.0)
        ticks, period = (20, 0.01) if quick else (1000, 0.01)
        await _paced(rig, True, ticks // 5, period)  # warm-up: first samples build the type store's caches
        paced = {flag: await _paced(rig, flag, ticks, period) for flag in (False, True)}
        base: list[float] = []
        on: list[float] = []
        for _ in range(reps):
            base.append(_per_op_us(rig.publish_step(False), iterations, budget))
            on.append(_per_op_us(rig.publish_step(True), iterations, budget))
        throughput = _throughput(rig, window)
        rig.stop_router()
        await asyncio.sleep(0.2 if quick else 0.5)  # the client notices its router went
        paced_dead = {flag: await _paced(rig, flag, ticks, period) for flag in (False, True)}
        base_dead: list[float] = []
        dead: list[float] = []
        for _ in range(reps):
            base_dead.append(_per_op_us(rig.publish_step(False), iterations, budget))
            dead.append(_per_op_us(rig.publish_step(True), iterations, budget))
        await rig.publisher.stop()
    finally:
        rig.close()
    put_rate, forwarded = _router_rate(_port(), window, settle=0.2 if quick else 0.5)
    n = len(rig.segments)
    figs = [
        Figure("zenoh", "try_publish + observe, router up", "µs/op", Stat.of(on), Stat.of(base),
               "try_publish, no observer", ratios(on, base),
               note="timed on the loop's thread while the worker publishes (GIL shared)"),
        Figure("zenoh", "try_publish + observe, router gone", "µs/op", Stat.of(dead), Stat.of(base_dead),
               "try_publish, no observer", ratios(dead, base_dead), note="session open, router closed"),
    ]
    (base_up, base_late), (on_up, on_late) = paced[False], paced[True]
    rate = f"{n} segments every {period * 1e3:g} ms ({n / period:.0f} updates/s), router up"
    figs += [
        Figure("zenoh", "paced: loop time per update", "µs", Stat.of(on_up), Stat.of(base_up), "no observer",
               note=rate + "; median of the ticks [min-max]"),
        Figure("zenoh", "paced: p99 loop time per update", "µs", Stat.of([_pct(on_up, 0.99)]),
               Stat.of([_pct(base_up, 0.99)]), "no observer"),
        Figure("zenoh", "paced: median tick lateness", "µs", Stat.of([_pct(on_late, 0.5)]),
               Stat.of([_pct(base_late, 0.5)]), "no observer", note="how late the loop woke (GIL shared)"),
        Figure("zenoh", "paced: p99 tick lateness", "µs", Stat.of([_pct(on_late, 0.99)]),
               Stat.of([_pct(base_late, 0.99)]), "no observer"),
    ]
    (base_up, base_late), (on_up, on_late) = paced_dead[False], paced_dead[True]
    figs += [
        Figure("zenoh", "paced, router gone: loop time per update", "µs", Stat.of(on_up), Stat.of(base_up),
               "no observer", note=rate.replace("router up", "router gone")),
        Figure("zenoh", "paced, router gone: p99 loop time per update", "µs", Stat.of([_pct(on_up, 0.99)]),
               Stat.of([_pct(base_up, 0.99)]), "no observer"),
        Figure("zenoh", "paced, router gone: p99 tick lateness", "µs", Stat.of([_pct(on_late, 0.99)]),
               Stat.of([_pct(base_late, 0.99)]), "no observer"),
    ]
    sent, got, superseded = throughput
    figs += [
        Figure("zenoh", "samples/s put by the worker", "1/s", Stat.of([sent]),
               note=f"{n} segment(s) updated in a tight loop; CDR + attachment + put + fleet JSON; "
                    f"{superseded:.0f} updates/s superseded (latest wins)"),
        Figure("zenoh", "samples/s received via the router", "1/s", Stat.of([got]), note="ROS data keys only"),
        Figure("zenoh", "router: samples/s put by one client", "1/s", Stat.of([put_rate]),
               note="bare zenoh put loop, 100 B + 33 B attachment"),
        Figure("zenoh", "router: samples/s forwarded to one subscriber", "1/s", Stat.of([forwarded]),
               note="received into a Rust ring buffer, counted after"),
    ]
    return figs


def _router_rate(port: int, window: float, settle: float) -> tuple[float, float]:
    """Samples/s one client puts through a router to one subscriber (a 100-byte payload, a 33-byte attachment,
    a declared publisher: what a segment's sample costs on the wire), received counted by a Rust-side handler."""
    router = _router(port)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    sender, receiver = zenoh.open(cfg), zenoh.open(cfg)
    try:
        sub = receiver.declare_subscriber("0/rate/**", zenoh.handlers.RingChannel(1 << 20))
        pub = sender.declare_publisher("0/rate/x/std_msgs::msg::dds_::Float64MultiArray_/RIHS01_" + "0" * 64)
        time.sleep(settle)  # the subscription reaches the router before the first put
        payload, att = bytes(100), bytes(33)
        sent = 0
        start = time.perf_counter()
        while time.perf_counter() - start < window:
            for _ in range(1000):
                pub.put(payload, attachment=att)
            sent += 1000
        elapsed = time.perf_counter() - start
        time.sleep(0.3)
        got = 0
        while sub.try_recv() is not None:
            got += 1
        return sent / elapsed, got / elapsed
    finally:
        for session in (sender, receiver, router):
            session.close()  # type: ignore[no-untyped-call]  # zenoh stub unannotated


def _throughput(rig: _Rig, window: float) -> tuple[float, float, float]:
    stats = rig.publisher.stats
    seqs = [0] * len(rig.segments)
    sent0, sup0, got0 = stats.samples, stats.superseded, rig.received
    start = time.perf_counter()
    while time.perf_counter() - start < window:
        for k, seg in enumerate(rig.segments):
            seg.try_publish(rig.data, Quality.GOOD, None)
            seqs[k] += 1
            rig.publisher.observe(seg)
        time.sleep(0)  # let the worker in as a real poll loop's idle time would
    elapsed = time.perf_counter() - start
    time.sleep(0.2)  # what was put before the end arrives
    return ((stats.samples - sent0) / elapsed, (rig.received - got0) / elapsed, (stats.superseded - sup0) / elapsed)
