"""Serial BMSs: parse cost per frame against a bare find + unpack of the same bytes, and the daemon's CPU use
polling the simulator at 10 Hz.

1. Parse cost, in-process, perf_counter over bounded loops, median of repetitions: what the driver does with
   one reply once its bytes arrived: the protocol's deframer (`feed`: start, length, end, checksum) and the
   payload decoder, for a JBD basic-info frame (16 cells, 3 sensors), a JBD cell-voltage frame, a Daly SOC
   frame and the issue's text record (checksum, split, regex, numbers). The baseline, measured in the same
   run and interleaved with it, is the least any parser must do: `bytes.find` of the start marker and one
   `struct.unpack_from` of the payload (for the text record: two finds and a split), no checks.
2. CPU at a 10 Hz poll: `python -m tools.sim.bms` on a pty in a process of its own, the real daemon on a map
   of one BMS (16 cells, 3 sensors) polled every 100 ms; the daemon's CPU time (all threads) over a window
   after a warm-up, as a share of one core. JBD does two exchanges per poll, Daly four (seven once a
   second); the frames device prints ten records a second on its own. Target: below 1 % of one core. The
   baseline, in the same repetition, is a bare asyncio poller in a process of its own (`--bare`): the same
   requests at the same rate over the same pty, each reply awaited by its byte count with `add_reader`, no
   timeout, no checks, no decoding, no segment: what the transport itself costs in Python.
Run alone: `python -m tools.bench.bms [--quick]`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import serial

from gatewayd.codecs import daly, jbd
from gatewayd.codecs.frames import FieldSpec, Kind, TextDeframer, decode_record, encode_record
from gatewayd.ctl.control_client import request
from gatewayd.shm.client import unlink
from tools.bench.common import Figure, Stat, child, cpu_ns, ratios, read_line, suffix, tail, until
from tools.sim.bms import TEXT_FORMAT, Battery

CPU_TARGET = 1.0  # % of one core at a 10 Hz poll
POLL = "100ms"
PROTOCOLS = ("jbd", "daly", "frames")


@dataclass(frozen=True, slots=True)
class Plan:
    """Parse loop size and repetitions; the daemon's warm-up polls and measured window (s), repetitions."""

    iterations: int
    reps: int
    warmup: int
    window: float
    cpu_reps: int


FULL = Plan(iterations=20_000, reps=7, warmup=20, window=10.0, cpu_reps=3)
QUICK = Plan(iterations=500, reps=2, warmup=3, window=1.0, cpu_reps=1)


# -- 1. parse cost -----------------------------------------------------------------------------------------


def _cases() -> dict[str, tuple[Callable[[], object], Callable[[], object]]]:
    """name -> (the driver's parse, the bare baseline), each parsing one whole frame."""
    battery = Battery(cells=16, temperatures=3)
    basic = jbd.encode_response(jbd.BASIC_INFO, jbd.encode_basic(battery.basic_info()))
    cells = jbd.encode_response(jbd.CELL_VOLTAGES, jbd.encode_cells(battery.cell_voltages()))
    soc = daly.encode_frame(daly.BMS, daly.SOC, daly.encode_soc(52.1, -10.0, 80.0))
    record = encode_record(TEXT_FORMAT, ["5274", "-1000", "SOC=80", "T=25.0"])
    specs = [FieldSpec("v", Kind.NUMBER, index=0), FieldSpec("i", Kind.NUMBER, index=1),
             FieldSpec("soc", Kind.NUMBER, regex=re.compile(r"SOC=(\d+)"))]
    jbd_d, daly_d, text_d = jbd.JbdDeframer(), daly.DalyDeframer(), TextDeframer(TEXT_FORMAT)
    head = struct.Struct(">HhHHHHHHHBBBBB3H")
    cell_words = struct.Struct(">16H")
    soc_words = struct.Struct(">HHHH")

    def jbd_basic() -> object:
        return jbd.decode_basic(jbd.decode_response(jbd_d.feed(basic)[0]).data)

    def jbd_cells() -> object:
        return jbd.decode_cells(jbd.decode_response(jbd_d.feed(cells)[0]).data)

    def daly_soc() -> object:
        return daly.decode_soc(daly.decode_frame(daly_d.feed(soc)[0]).data)

    def text() -> object:
        return decode_record(TEXT_FORMAT, specs, text_d.body(text_d.feed(record)[0]))

    def bare_text() -> object:
        start = record.find(b"#")
        return record[start + 1 : record.find(b"\r\n", start)].split(b",")

    return {
        "JBD basic info (0x03, 16 cells, 3 NTC)": (jbd_basic, lambda: head.unpack_from(basic, basic.find(0xDD) + 4)),
        "JBD cell voltages (0x04, 16 cells)": (jbd_cells, lambda: cell_words.unpack_from(cells, cells.find(0xDD) + 4)),
        "Daly SOC (0x90)": (daly_soc, lambda: soc_words.unpack_from(soc, soc.find(0xA5) + 4)),
        "text record (xor8, index + regex)": (text, bare_text),
    }


def _per_op_us(step: Callable[[], object], iterations: int) -> float:
    start = time.perf_counter()
    for _ in range(iterations):
        step()
    return (time.perf_counter() - start) * 1e6 / iterations


def parse_figures(plan: Plan) -> list[Figure]:
    """µs per frame of each parse against its baseline, interleaved per repetition."""
    figures = []
    for name, (parse, bare) in _cases().items():
        ours, base = [], []
        for _ in range(plan.reps):
            ours.append(_per_op_us(parse, plan.iterations))
            base.append(_per_op_us(bare, plan.iterations))
        figures.append(Figure("bms", f"parse: {name}", "µs/frame", Stat.of(ours), Stat.of(base),
                              "bytes.find + struct.unpack_from", ratios(ours, base),
                              note="deframe (checksum, resync) + decode"))
    return figures


# -- 2. daemon CPU at 10 Hz --------------------------------------------------------------------------------

BMS_MAP = """\
buses:
  uart: {{kind: serial, device: "{link}", baudrate: 115200, timeout: 200ms}}
devices:
  bms:
    bus: uart
    protocol: {protocol}
    poll: {poll}
{body}
"""
BMS_BODY = """\
    cells: 16
    temperatures: 3
    segment: {segment}
    overcurrent: 60
    state_file: energy.json
"""
FRAMES_BODY = """\
    frame: {{start: "#", end: "\\r\\n", separator: ",", checksum: xor8}}
    segments:
      {segment}:
        direction: to_ros
        fields:
          voltage: {{type: REAL, from: {{index: 0}}, scale: 0.01, unit: V}}
          current: {{type: REAL, from: {{index: 1}}, scale: 0.01, unit: A}}
          soc:     {{type: USINT, from: {{regex: "SOC=(\\\\d+)"}}, unit: "%"}}
"""


async def _status(socket: str) -> dict[str, Any]:
    status: dict[str, Any] = (await request(socket, "status"))["status"]
    return status


# Per poll, the bare poller's (request, reply length) pairs: the driver's exchanges for 16 cells, 3 sensors.
_JBD = ((jbd.encode_request(jbd.BASIC_INFO), 7 + 23 + 2 * 3), (jbd.encode_request(jbd.CELL_VOLTAGES), 7 + 32))
_DALY_FAST = tuple((daly.encode_request(c), 13 * n) for c, n in ((daly.SOC, 1), (daly.MOS, 1), (daly.CELLS, 6),
                                                                  (daly.FAILURES, 1)))
_DALY_SLOW = tuple((daly.encode_request(c), 13) for c in (daly.STATUS, daly.TEMPERATURES, daly.BALANCE))


async def bare_poll(protocol: str, link: str, seconds: float) -> float:
    """The baseline poller: % of one core over `seconds` (frames: only reading the records)."""
    port = serial.Serial(link, 115200, timeout=0, exclusive=True)
    fd = port.fileno()
    os.set_blocking(fd, False)
    loop = asyncio.get_running_loop()
    state: dict[str, Any] = {"want": 0, "got": 0, "future": None}

    def readable() -> None:
        state["got"] += len(os.read(fd, 1024))
        future = state["future"]
        if future is not None and state["got"] >= state["want"] and not future.done():
            future.set_result(None)

    loop.add_reader(fd, readable)

    async def ask(message: bytes, length: int) -> None:
        state.update(want=length, got=0, future=loop.create_future())
        os.write(fd, message)
        await state["future"]  # no timeout: the least a poller does (the child's caller bounds the run)

    async def one_poll(n: int) -> None:
        if protocol == "jbd":
            pairs: tuple[tuple[bytes, int], ...] = _JBD
        elif protocol == "daly":
            pairs = _DALY_FAST + (_DALY_SLOW if n % 10 == 0 else ())
        else:
            return
        for message, length in pairs:
            await ask(message, length)

    for n in range(10):  # warm-up
        await one_poll(n)
    c0, t0 = time.process_time(), time.monotonic()
    due, n = t0, 0
    while time.monotonic() - t0 < seconds:
        await one_poll(n)
        n += 1
        due += 0.1
        await asyncio.sleep(max(0.0, due - time.monotonic()))
    share = (time.process_time() - c0) / (time.monotonic() - t0) * 100
    loop.remove_reader(fd)
    port.close()
    return share


async def _bare_share(protocol: str, link: Path, plan: Plan) -> float:
    async with child("-m", "tools.bench.bms", "--bare", protocol, "--link", str(link), "--seconds",
                     str(plan.window)) as proc:
        line = await read_line(proc, plan.window + 30, "the bare poller's result")
    return float(line)


async def cpu_share(tmp: Path, protocol: str, plan: Plan) -> tuple[float, int, int, float]:
    """One repetition: (% of one core, polls or records in the window, errors in it, the bare poller's %)."""
    sfx = suffix()
    link, socket, segment = tmp / f"tty_{sfx}", str(tmp / f"{sfx}.sock"), f"bench_bms_{sfx}"
    body = (FRAMES_BODY if protocol == "frames" else BMS_BODY).format(segment=segment)
    map_path = tmp / f"{sfx}.yaml"
    map_path.write_text(BMS_MAP.format(link=link, protocol=protocol, poll=POLL, body=body))
    log = open(tmp / f"{sfx}.log", "wb")  # noqa: SIM115 - closed below, after the child is gone
    try:
        async with child("-m", "tools.sim.bms", "--protocol", protocol, "--link", str(link), "--period", "0.1",
                         "--cells", "16", "--temperatures", "3") as sim:
            await read_line(sim, 20.0, "the simulator's bms line")
            await read_line(sim, 20.0, "the simulator's ready")
            args = ("-m", "gatewayd.runtime.daemon", "--config", str(map_path), "--control-socket", socket,
                    "--log", "json")
            async with child(*args, stdout=log) as proc:

                async def warm() -> bool:
                    if proc.returncode is not None:
                        raise RuntimeError(f"gatewayd exited {proc.returncode}:\n{tail(log.name)}")
                    dev = (await _status(socket))["devices"]["bms"]
                    return bool(dev["polls"] >= plan.warmup and dev["state"] == "GOOD")

                await until(warm, 30.0, "gatewayd to poll the BMS")
                before = (await _status(socket))["devices"]["bms"]
                cpu0, t0 = cpu_ns(proc.pid), time.monotonic()
                await asyncio.sleep(plan.window)
                cpu1, t1 = cpu_ns(proc.pid), time.monotonic()
                after = (await _status(socket))["devices"]["bms"]
            bare = await _bare_share(protocol, link, plan)  # the same simulator, the daemon gone
    finally:
        log.close()
        unlink(segment)
    work = "records" if protocol == "frames" else "polls"
    done = after["driver"][work] - before["driver"][work] if work == "records" else after["polls"] - before["polls"]
    return (cpu1 - cpu0) / 1e9 / (t1 - t0) * 100, done, after["errors"] - before["errors"], bare


async def cpu_figures(plan: Plan) -> list[Figure]:
    """Per protocol, `cpu_reps` fresh daemon + simulator pairs."""
    figures = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-bms-") as tmp:
        for protocol in PROTOCOLS:
            samples = [await cpu_share(Path(tmp), protocol, plan) for _ in range(plan.cpu_reps)]
            share = Stat.of([s[0] for s in samples])
            bare = [s[3] for s in samples]
            rate = Stat.of([s[1] / plan.window for s in samples])
            errors = sum(s[2] for s in samples)
            what = "records/s printed by the device" if protocol == "frames" else "polls/s"
            figures.append(Figure("bms", f"daemon CPU, {protocol} at 10 Hz", "% of a core", share,
                                  Stat.of(bare), "bare asyncio poller, same requests",
                                  ratios([s[0] for s in samples], bare),
                                  target=f"< {CPU_TARGET:g} %", met=share.median < CPU_TARGET,
                                  note=f"{rate.median:.1f} {what}, {errors} errors; {plan.window:g} s windows"))
    return figures


async def run(quick: bool) -> list[Figure]:
    """Parse costs, then the daemon's CPU per protocol."""
    plan = QUICK if quick else FULL
    return parse_figures(plan) + await cpu_figures(plan)


def main() -> int:
    """`python -m tools.bench.bms [--quick]`: the figures as JSON lines (`--bare`: the baseline poller alone)."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.bms", description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--bare", choices=PROTOCOLS, help="run the baseline poller on --link, print its CPU %%")
    parser.add_argument("--link")
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    if args.bare:
        print(asyncio.run(bare_poll(args.bare, args.link, args.seconds)), flush=True)
        return 0
    for figure in asyncio.run(run(args.quick)):
        print(json.dumps(figure.as_json()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
