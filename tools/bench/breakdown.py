"""Where a poll's CPU goes: each step of gatewayd's device cycle timed alone, in-process, with real objects.

The overhead benchmark measures the daemon as a whole; this one explains its figure. For one conveyor-shaped
device (the overhead benchmark's map) against a server in its own process, it times, in CPU µs per poll:
the driver's read of the plan vs the same requests on a bare pymodbus client, decode of the fields,
Layout.pack, Segment.try_publish, the command segment's read + unpack + CommandTracker.observe, the
heartbeats and the re-creation checks of both segments, and a whole `DeviceTask.cycle()` (all of them plus
the asyncio glue). Polls here run back to back (no period), so timer and epoll costs of pacing are not in it.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import defaultdict
from collections.abc import Awaitable, Callable
from typing import Any

from gatewayd import drivers
from gatewayd.codecs.modbus import decoder
from gatewayd.config import loads
from gatewayd.model import Config, Direction, Quality
from gatewayd.runtime.commands import CommandTracker
from gatewayd.runtime.device import DeviceTask
from gatewayd.runtime.link import BusLink
from gatewayd.runtime.registers import RegisterBus
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import layout_of
from gatewayd.shm.segment import Segment
from tools.bench import bare
from tools.bench.common import Figure, Stat, child, ratios, read_line, suffix
from tools.bench.overhead import render_map

FULL = (5, 2000)  # repetitions, polls per repetition
QUICK = (1, 100)
PURE = 10  # pure (no IO) steps run PURE times as many iterations, for a finer clock reading


async def _cpu_per(n: int, step: Callable[[], Awaitable[Any]]) -> float:
    """CPU µs per call of an async step, over n calls."""
    t0 = time.process_time_ns()
    for _ in range(n):
        await step()
    return (time.process_time_ns() - t0) / 1000 / n


def _cpu_per_sync(n: int, step: Callable[[], object]) -> float:
    t0 = time.process_time_ns()
    for _ in range(n):
        step()
    return (time.process_time_ns() - t0) / 1000 / n


async def _io_steps(config: Config, polls: int, out: dict[str, float]) -> dict[Any, int]:
    """Driver read vs bare reads; returns a register image for the pure steps."""
    device = config.devices[0]
    bus = config.bus(device.bus)
    plan = bare.plan_of(device)
    driver = drivers.create(bus)
    await driver.connect()
    image: dict[Any, int] = {}

    async def read() -> None:
        image.update(await driver.read(device.unit_id, plan, timeout=device.timeout))

    try:
        out["driver.read (the plan's 4 requests)"] = await _cpu_per(polls, read)
    finally:
        await driver.close()
    client = await bare.connect(bus)
    reads = [(getattr(client, bare._READS[r.table]), r.address, r.count) for r in plan]

    async def bare_read() -> None:
        for fn, address, count in reads:
            await fn(address, count=count, device_id=device.unit_id)

    try:
        out["bare pymodbus reads (same 4 requests)"] = await _cpu_per(polls, bare_read)
    finally:
        client.close()
    return image


async def _shm_steps(config: Config, image: dict[Any, int], polls: int, out: dict[str, float]) -> None:
    device = config.devices[0]
    state_model, cmd_model = device.segments
    state = Segment(layout_of(state_model), Direction.TO_ROS, config.gateway.shm)
    cmd = Segment(layout_of(cmd_model), Direction.TO_DEVICE, config.gateway.shm)
    state.open()
    cmd.open()
    try:
        fields = state_model.fields
        decoders = [(f.name, decoder(f)) for f in fields]  # prepared once, as the runtime does
        values = {name: dec(image) for name, dec in decoders}
        pack, unpack = state.layout.pack, cmd.layout.unpack
        data = pack(values)
        n = polls * PURE
        out["decode (5 fields)"] = _cpu_per_sync(n, lambda: {name: dec(image) for name, dec in decoders})
        out["Layout.pack"] = _cpu_per_sync(n, lambda: pack(values))
        out["Segment.try_publish"] = _cpu_per_sync(n, lambda: state.try_publish(data, Quality.GOOD, time.time_ns()))
        tracker = CommandTracker(cmd_model)

        async def command() -> None:
            snap = await cmd.read()
            tracker.observe(unpack(snap.data), snap.writer_seq, time.monotonic())

        out["command read + unpack + observe"] = await _cpu_per(n, command)

        async def beats() -> None:
            await state.heartbeat()
            await cmd.heartbeat()

        out["heartbeat x2"] = await _cpu_per(n, beats)
        out["check x2 (re-creation)"] = _cpu_per_sync(n, lambda: (state.check(), cmd.check()))
    finally:
        state.close()
        cmd.close()


async def _cycle(config: Config, polls: int, out: dict[str, float]) -> None:
    device = config.devices[0]
    bus = config.bus(device.bus)
    link = BusLink(bus, RegisterBus(bus, drivers.create(bus)))
    task = DeviceTask(device, link, config.gateway.shm, bus.timeout)  # as gatewayd.runtime.gateway builds it
    task.open_segments()
    try:
        await task.cycle()  # connects and writes the startup safe values: not a steady-state poll
        out["DeviceTask.cycle (whole poll)"] = await _cpu_per(polls, task.cycle)
        if task.stats.errors:
            raise RuntimeError(f"the device task failed: {task.stats.last_error}")
    finally:
        await task.stop()
        await link.close()


async def repetition(port: int, polls: int) -> dict[str, float]:
    """Every step timed once against the server at `port`, on fresh segments; µs per poll by step name."""
    sfx = suffix()
    text, names = render_map([port], sfx, "/nonexistent/control.sock")
    config = loads(text, "<breakdown>")
    out: dict[str, float] = {}
    try:
        image = await _io_steps(config, polls, out)
        await _shm_steps(config, image, polls, out)
        await _cycle(config, polls, out)
    finally:
        for name in names:
            unlink(name)
    return out


async def run(quick: bool) -> list[Figure]:
    """The benchmark: repetitions against one server process, each step's median and spread."""
    reps, polls = QUICK if quick else FULL
    samples: dict[str, list[float]] = defaultdict(list)
    async with child("-m", "tools.bench.farm", "--count", "1", "--lifetime", "600") as farm:
        port = json.loads(await read_line(farm, 30.0, "the server's port"))["ports"][0]
        await read_line(farm, 30.0, "ready")
        async with asyncio.timeout(300):
            for _ in range(reps):
                for name, us in (await repetition(port, polls)).items():
                    samples[name].append(us)
    bare_key = "bare pymodbus reads (same 4 requests)"
    bare_us = Stat.of(samples[bare_key])
    out = []
    for name, values in samples.items():
        if name.startswith(("DeviceTask.cycle", "driver.read")):
            out.append(Figure("breakdown", name, "µs/poll", Stat.of(values), bare_us, "bare pymodbus reads",
                              ratios(values, samples[bare_key]), note="in-process, unpaced"))
        else:
            out.append(Figure("breakdown", name, "µs/poll", Stat.of(values)))
    return out
