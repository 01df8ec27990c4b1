"""Gateway overhead: CPU per poll of the real daemon polling N devices vs bare loops doing the same reads.

One repetition, for N devices:
1. gatewayd runs as its own process on a generated map: N conveyor-shaped devices (one bus and server each,
   poll 10 ms), each with a to_ros segment (4 read requests per poll, decoded, packed, published with its
   sidecar) and a to_device segment (read under its semaphore every poll) — everything a poll costs.
2. After a warm-up, the daemon's process CPU clock and its poll counters (control socket `status`) are read
   at the start and end of a fixed window.
3. Two bare loops then each do exactly as many polls per device, with the same requests on the same grid, in
   a process of their own, and measure their own CPU over them: `tools.bench.bare` (pymodbus, asyncio) and
   `tools/bench/c/bare_loop.c` (libmodbus's C client, one thread; gcc -O2, built once per run).
The servers (`tools.bench.farm`) run in a third process, counted in none. Ratio = gateway / bare. The target
(issue 11) is against the libmodbus loop; where libmodbus cannot be built it falls back to the pymodbus loop,
and the figure's baseline and note say so. The pymodbus ratio is reported beside it either way, so that
figures from before the C loop stay comparable.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gatewayd.config import load
from gatewayd.ctl.control_client import request
from gatewayd.model import ModbusTcpBus
from gatewayd.shm.client import unlink
from tools.bench.bare import plan_of
from tools.bench.common import Figure, Stat, child, cpu_ns, ratios, read_line, suffix, tail, until

TARGET = 1.25  # gateway CPU per poll / bare loop CPU per poll (issue 2, section 12; issue 11: libmodbus)
POLL = "10ms"
C_SOURCE = Path(__file__).parent / "c" / "bare_loop.c"
LIBMODBUS = "bare libmodbus loop (C)"
PYMODBUS = "bare pymodbus loop"

STATE_FIELDS = """\
          part_present:   {type: BOOL,  from: {coil: 0}}
          belt_speed:     {type: REAL,  from: {holding: 10, encoding: float32, word_order: big}, unit: m/s}
          parts_count:    {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature:    {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40, unit: degC}
          label:          {type: "STRING[16]", from: {holding: 30, count: 8}}
"""
CMD_FIELDS = """\
          packing_done:   {type: BOOL, to: {coil: 5}, once: true, safe: false}
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, min: 0, max: 2.5, on_range: clamp, safe: 0}
"""


@dataclass(frozen=True, slots=True)
class Plan:
    """How much to measure: device counts, repetitions, the window and warm-up of each."""

    counts: tuple[int, ...]
    reps: int
    window: float  # seconds of measured polling
    warmup: int  # unmeasured polls per device first


FULL = Plan(counts=(1, 4, 16), reps=5, window=5.0, warmup=50)
QUICK = Plan(counts=(1,), reps=1, window=1.0, warmup=5)


@dataclass(frozen=True, slots=True)
class Sample:
    """One repetition's result."""

    gateway_us: float  # gatewayd CPU µs per poll (all devices' polls)
    bare_us: float  # the pymodbus loop
    c_us: float | None  # the libmodbus loop, None where it did not build
    polls: int
    rate: float  # polls per second achieved by the daemon, all devices
    errors: int
    overruns: int


def render_map(ports: list[int], sfx: str, socket: str) -> tuple[str, list[str]]:
    """A map of len(ports) conveyor-shaped devices, and its segment names (for the clean-up)."""
    lines = ["gateway:", '  shm: {mode: "0600", group: null, lock_timeout: 50ms}', f"  control_socket: {socket}",
             "buses:"]
    lines += [
        f"  b{i}: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 500ms, backoff: {{min: 50ms, max: 1s}}}}"
        for i, port in enumerate(ports)
    ]
    lines.append("devices:")
    names: list[str] = []
    for i in range(len(ports)):
        state, cmd = f"bench_state{i}_{sfx}", f"bench_cmd{i}_{sfx}"
        names += [state, cmd]
        lines += [f"  dev{i}:", f"    bus: b{i}", "    unit_id: 1", f"    poll: {POLL}", "    segments:",
                  f"      {state}:", "        direction: to_ros", "        fields:", STATE_FIELDS.rstrip("\n"),
                  f"      {cmd}:", "        direction: to_device", "        deadman: 500ms", "        fields:",
                  CMD_FIELDS.rstrip("\n")]
    return "\n".join(lines) + "\n", names


async def _status(socket: str) -> dict[str, Any]:
    reply = await request(socket, "status")
    status: dict[str, Any] = reply["status"]
    return status


def _devices(status: dict[str, Any]) -> dict[str, dict[str, Any]]:
    devices: dict[str, dict[str, Any]] = status["devices"]
    return devices


async def measure_gateway(tmp: Path, ports: list[int], plan: Plan) -> tuple[dict[str, int], int, dict[str, int], str]:
    """Run gatewayd for one window: (polls per device, CPU ns, error/overrun counts, map path)."""
    sfx = suffix()
    socket = str(tmp / f"{sfx}.sock")
    text, names = render_map(ports, sfx, socket)
    map_path = tmp / f"{sfx}.yaml"
    map_path.write_text(text)
    log = open(tmp / f"{sfx}.log", "wb")  # noqa: SIM115 - closed below, after the child is gone
    try:
        args = ("-m", "gatewayd.runtime.daemon", "--config", str(map_path), "--control-socket", socket, "--log", "json")
        async with child(*args, stdout=log) as proc:

            async def warm() -> bool:
                if proc.returncode is not None:
                    raise RuntimeError(f"gatewayd exited {proc.returncode}:\n{tail(log.name)}")
                devices = _devices(await _status(socket))
                return all(d["polls"] >= plan.warmup and d["state"] == "GOOD" for d in devices.values())

            await until(warm, 30.0, "gatewayd to poll every device")
            before = _devices(await _status(socket))
            cpu0 = cpu_ns(proc.pid)
            await asyncio.sleep(plan.window)  # the measured window: the daemon polls on its own meanwhile
            cpu1 = cpu_ns(proc.pid)
            after = _devices(await _status(socket))
    finally:
        log.close()
        for name in names:
            unlink(name)
    polls = {name: after[name]["polls"] - before[name]["polls"] for name in after}
    counts = {key: sum(after[n][key] - before[n][key] for n in after) for key in ("errors", "overruns")}
    return polls, cpu1 - cpu0, counts, str(map_path)


async def measure_bare(map_path: str, polls: list[int], plan: Plan) -> tuple[int, float]:
    """The pymodbus baseline for the same map and poll counts: (CPU ns, wall s)."""
    args = ("-m", "tools.bench.bare", "--map", map_path, "--polls", ",".join(map(str, polls)),
            "--warmup", str(plan.warmup), "--limit", str(plan.window * 10 + 30))
    async with child(*args) as proc:
        line = await read_line(proc, plan.window * 10 + 40, "the bare loop's result")
        code = await proc.wait()
    if code != 0:
        raise RuntimeError(f"the bare loop failed ({code}): {line}")
    result = json.loads(line)
    return int(result["cpu_ns"]), float(result["wall_s"])


def build_c(tmp: Path) -> Path | str:
    """The libmodbus bare loop built into `tmp` (once per run), or why it cannot be."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return "no gcc"
    binary = tmp / "bare_loop"
    cmd = [gcc, "-O2", "-Wall", "-I/usr/include/modbus", str(C_SOURCE), "-o", str(binary), "-lmodbus"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if result.returncode != 0:
        first = result.stderr.strip().splitlines()[0] if result.stderr.strip() else "gcc failed"
        return f"libmodbus did not build (libmodbus-dev missing? tools/deps.sh installs it): {first}"
    return binary


def c_args(map_path: str, polls: Sequence[int], warmup: int) -> list[str]:
    """bare_loop's command line for the map: per device its connection, grid and plan as table/address/count."""
    config = load(map_path)
    if len(polls) != len(config.devices):
        raise ValueError(f"{len(polls)} poll counts for {len(config.devices)} devices")
    args = [str(warmup)]
    for device, n in zip(config.devices, polls, strict=True):
        bus = config.bus(device.bus)
        if not isinstance(bus, ModbusTcpBus):
            raise TypeError(f"bus {bus.name} is {bus.kind}: the bare loop speaks Modbus TCP only")
        args += ["-d", bus.host, str(bus.port), str(device.unit_id), str(round(device.poll * 1e9)),
                 str(round(bus.timeout * 1e6)), str(n)]
        for read in plan_of(device):
            args += [read.table.value, str(read.address), str(read.count)]
    return args


async def measure_c(binary: Path, map_path: str, polls: list[int], plan: Plan) -> tuple[int, float]:
    """The libmodbus baseline for the same map and poll counts: (CPU ns, wall s)."""
    proc = await asyncio.create_subprocess_exec(str(binary), *c_args(map_path, polls, plan.warmup),
                                                stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), plan.window * 10 + 40)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise RuntimeError("no result from the libmodbus loop in time") from None
    if proc.returncode != 0:
        raise RuntimeError(f"the libmodbus loop failed ({proc.returncode}): {err.decode(errors='replace')[-2000:]}")
    result = json.loads(out.decode().strip().splitlines()[-1])
    return int(result["cpu_ns"]), float(result["wall_s"])


async def repetition(tmp: Path, ports: list[int], plan: Plan, c_loop: Path | None) -> Sample:
    """One paired measurement: the daemon for a window, then each bare loop for as many polls."""
    polls, gw_ns, counts, map_path = await measure_gateway(tmp, ports, plan)
    per_device = [polls[f"dev{i}"] for i in range(len(ports))]
    total = sum(per_device)
    bare_ns, _ = await measure_bare(map_path, per_device, plan)
    c_us = None
    if c_loop is not None:
        c_ns, _ = await measure_c(c_loop, map_path, per_device, plan)
        c_us = c_ns / 1000 / total
    return Sample(gw_ns / 1000 / total, bare_ns / 1000 / total, c_us, total, total / plan.window,
                  counts["errors"], counts["overruns"])


def figures(count: int, samples: list[Sample], skipped: str) -> list[Figure]:
    """The lines of one device count: CPU per poll against the target's baseline (libmodbus, else pymodbus),
    against pymodbus, the difference to the target's baseline, and the two bare loops against each other."""
    label = f"{count} device{'s' * (count > 1)}"
    gw = [s.gateway_us for s in samples]
    py = [s.bare_us for s in samples]
    c = [s.c_us for s in samples if s.c_us is not None]
    rate = Stat.of([s.rate for s in samples])
    errors = sum(s.errors for s in samples)
    note = f"{rate.median:.0f} polls/s achieved ({count} x {POLL}), {sum(s.overruns for s in samples)} overruns"
    if errors:
        note += f", {errors} poll errors"
    r_py = ratios(gw, py)
    if len(c) != len(samples):  # no libmodbus: the target falls back to the pymodbus loop
        return [
            Figure("overhead", f"{label}: CPU per poll", "µs/poll", Stat.of(gw), Stat.of(py), PYMODBUS, r_py,
                   f"<= {TARGET}x bare pymodbus", r_py.median <= TARGET,
                   f"{note}; target against pymodbus, libmodbus loop skipped: {skipped}"),
            Figure("overhead", f"{label}: added by gatewayd", "µs/poll",
                   Stat.of([g - b for g, b in zip(gw, py, strict=True)]),
                   note="gateway minus the bare pymodbus loop, per repetition"),
        ]
    r_c = ratios(gw, c)
    return [
        Figure("overhead", f"{label}: CPU per poll", "µs/poll", Stat.of(gw), Stat.of(c), LIBMODBUS, r_c,
               f"<= {TARGET}x bare libmodbus", r_c.median <= TARGET, note),
        Figure("overhead", f"{label}: CPU per poll vs pymodbus", "µs/poll", Stat.of(gw), Stat.of(py), PYMODBUS,
               r_py, note="the baseline of earlier runs, for comparison"),
        Figure("overhead", f"{label}: added by gatewayd", "µs/poll",
               Stat.of([g - b for g, b in zip(gw, c, strict=True)]),
               note="gateway minus the bare libmodbus loop, per repetition"),
        Figure("overhead", f"{label}: bare pymodbus vs libmodbus", "µs/poll", Stat.of(py), Stat.of(c), LIBMODBUS,
               ratios(py, c), note="what the Python client and asyncio cost over the C client alone"),
    ]


async def run(quick: bool) -> list[Figure]:
    """Every device count, `reps` paired repetitions each; servers shared by all of them."""
    plan = QUICK if quick else FULL
    out: list[Figure] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-") as tmpdir:
        tmp = Path(tmpdir)
        built = build_c(tmp)
        c_loop, skipped = (None, built) if isinstance(built, str) else (built, "")
        lifetime = str(len(plan.counts) * plan.reps * (plan.window * 5 + 60) + 60)
        async with child("-m", "tools.bench.farm", "--count", str(max(plan.counts)), "--lifetime", lifetime) as farm:
            ports = json.loads(await read_line(farm, 30.0, "the servers' ports"))["ports"]
            if await read_line(farm, 30.0, "ready") != "ready":
                raise RuntimeError("the servers did not start")
            for count in plan.counts:
                samples = [await repetition(tmp, ports[:count], plan, c_loop) for _ in range(plan.reps)]
                out += figures(count, samples, skipped)
    return out
