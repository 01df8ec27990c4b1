"""Segment publish: Layout.pack + Segment.try_publish of a 200-byte struct vs a C sem_wait/memcpy/sem_post loop.

The struct is a plausible machine state (joint arrays, scaled analog values, counters, a status word, flags,
two strings): 24 fields, 200 bytes on the board ABI. Timed in-process with perf_counter over a bounded loop,
median of repetitions, with the garbage collector on as in the daemon. try_publish is the daemon's whole hot
path for a to_ros segment: take the semaphore without blocking, pwrite the data, advance the sequence,
pwrite the sidecar's daemon part (quality, sequence, update times, heartbeat), post. The C loop
(tools/bench/c/publish_loop.c, gcc -O2, built at run time) is robin_bridge's copy: sem_wait, memcpy into the
mapping, sem_post.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from gatewayd.config import loads
from gatewayd.model import Direction, Quality, ShmSettings, Value
from gatewayd.shm.client import unlink
from gatewayd.shm.layout import Layout, layout_of
from gatewayd.shm.segment import Segment
from tools.bench.common import Figure, Stat, ratios, suffix

TARGET_US = 5.0  # pack + publish, µs (issue 2, section 12); 2 µs would be excellent
EXCELLENT_US = 2.0
C_SOURCE = Path(__file__).parent / "c" / "publish_loop.c"

MAP = """\
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: 1502}}
devices:
  cell:
    bus: plc
    unit_id: 1
    segments:
      {name}:
        direction: to_ros
        fields:
          joints:       {{type: "ARRAY[0..5] OF REAL", from: {{input: 0, encoding: float32}}, unit: rad}}
          velocities:   {{type: "ARRAY[0..5] OF REAL", from: {{input: 12, encoding: float32}}, unit: rad/s}}
          torques:      {{type: "ARRAY[0..5] OF REAL", from: {{input: 24, encoding: float32}}, unit: N.m}}
          temperature:  {{type: LREAL, from: {{holding: 0, encoding: int16}}, scale: 0.1, offset: -40, unit: degC}}
          pressure:     {{type: LREAL, from: {{holding: 1, encoding: int16}}, scale: 0.01, unit: bar}}
          flow:         {{type: LREAL, from: {{holding: 2, encoding: uint16}}, scale: 0.1, unit: l/min}}
          voltage:      {{type: LREAL, from: {{holding: 3, encoding: uint16}}, scale: 0.1, unit: V}}
          position:     {{type: LINT,  from: {{holding: 4, encoding: int64}}}}
          parts_count:  {{type: UDINT, from: {{input: 36, encoding: uint32}}}}
          cycle_count:  {{type: UDINT, from: {{input: 38, encoding: uint32}}}}
          status_word:  {{type: UINT,  from: {{input: 40, encoding: uint16}}}}
          alarm_code:   {{type: UINT,  from: {{input: 41, encoding: uint16}}}}
          job:          {{type: UINT,  from: {{input: 42, encoding: uint16}}}}
          override:     {{type: UINT,  from: {{input: 43, encoding: uint16}}, unit: "%"}}
          servo_on:     {{type: BOOL,  from: {{coil: 0}}}}
          running:      {{type: BOOL,  from: {{coil: 1}}}}
          alarm:        {{type: BOOL,  from: {{coil: 2}}}}
          estop:        {{type: BOOL,  from: {{coil: 3}}}}
          in_position:  {{type: BOOL,  from: {{coil: 4}}}}
          remote:       {{type: BOOL,  from: {{coil: 5}}}}
          hold:         {{type: BOOL,  from: {{coil: 6}}}}
          door_closed:  {{type: BOOL,  from: {{coil: 7}}}}
          label:        {{type: "STRING[31]", from: {{holding: 10, count: 16}}}}
          recipe:       {{type: "STRING[31]", from: {{holding: 30, count: 16}}}}
"""

VALUES: Mapping[str, Value] = {
    "joints": (0.1, -0.52, 1.57, 0.0, 0.78, -3.1),
    "velocities": (0.01, 0.0, -0.2, 0.0, 0.05, 0.0),
    "torques": (1.5, 12.25, -3.0, 0.5, 0.125, 0.0),
    "temperature": 25.2,
    "pressure": 6.02,
    "flow": 12.5,
    "voltage": 230.4,
    "position": -123456789,
    "parts_count": 48211,
    "cycle_count": 1_204_551,
    "status_word": 0x0033,
    "alarm_code": 0,
    "job": 2,
    "override": 80,
    "servo_on": True,
    "running": True,
    "alarm": False,
    "estop": False,
    "in_position": True,
    "remote": True,
    "hold": False,
    "door_closed": True,
    "label": "cell 3 / HC10 / left",
    "recipe": "PALLET-EU-1200x800",
}


@dataclass(frozen=True, slots=True)
class Plan:
    """Loop sizes: iterations per repetition (bounded by `budget` seconds each) and repetitions."""

    iterations: int
    reps: int
    budget: float


FULL = Plan(iterations=50_000, reps=9, budget=5.0)
QUICK = Plan(iterations=2_000, reps=2, budget=1.0)


def layout(name: str) -> Layout:
    """The benchmark struct's layout for a segment called `name`."""
    config = loads(MAP.format(name=name), "<publish bench>")
    return layout_of(config.devices[0].segments[0])


def per_op_us(step: Callable[[], object], plan: Plan) -> float:
    """µs per call of `step` over one repetition: `plan.iterations` calls, fewer if the budget runs out."""
    chunk = min(1000, plan.iterations)
    done = 0
    start = time.perf_counter()
    deadline = start + plan.budget
    while done < plan.iterations:
        for _ in range(chunk):
            step()
        done += chunk
        if time.perf_counter() > deadline:
            break
    return (time.perf_counter() - start) * 1e6 / done


def python_samples(plan: Plan) -> dict[str, list[float]]:
    """pack, try_publish and both, interleaved per repetition so that noise hits all three alike."""
    name = f"pub_{suffix()}"
    lay = layout(name)
    segment = Segment(lay, Direction.TO_ROS, ShmSettings(mode=0o600))
    segment.open()
    try:
        pack = lay.pack
        publish = segment.try_publish
        data = pack(VALUES)
        good = Quality.GOOD

        def both() -> None:
            if not publish(pack(VALUES), good, None):
                raise RuntimeError("the semaphore was taken: nobody else should hold it")

        steps: dict[str, Callable[[], object]] = {
            "pack": lambda: pack(VALUES),
            "try_publish": lambda: publish(data, good, None),
            "pack+try_publish": both,
        }
        samples: dict[str, list[float]] = {k: [] for k in steps}
        for _ in range(plan.reps):
            for key, step in steps.items():
                samples[key].append(per_op_us(step, plan))
        return samples
    finally:
        segment.close()
        unlink(name)


def c_samples(size: int, plan: Plan) -> list[float] | None:
    """µs per sem_wait/memcpy/sem_post of the C loop, one per repetition; None without gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    name = f"pubc_{suffix()}"
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-c-") as tmp:
        binary = Path(tmp) / "publish_loop"
        subprocess.run([gcc, "-O2", "-Wall", "-o", str(binary), str(C_SOURCE), "-pthread", "-lrt"],
                       check=True, capture_output=True, timeout=60)
        try:
            out = subprocess.run([str(binary), name, str(size), str(plan.iterations * 10), str(plan.reps)],
                                 check=True, capture_output=True, text=True, timeout=plan.budget * plan.reps + 30)
        finally:
            unlink(name)
    return [float(line) / 1000 for line in out.stdout.split()]


def run_sync(quick: bool) -> list[Figure]:
    """Python repetitions, then the C loop with as many repetitions, then the figures."""
    plan = QUICK if quick else FULL
    probe = layout("probe")
    size = probe.size
    py = python_samples(plan)
    c = c_samples(size, plan)
    c_stat = Stat.of(c) if c else None
    label = f"{size}-byte struct, {len(probe.slots)} fields"
    both = Stat.of(py["pack+try_publish"])
    figs = [
        Figure("publish", "Layout.pack", "µs/op", Stat.of(py["pack"]), note=label),
        Figure("publish", "Segment.try_publish", "µs/op", Stat.of(py["try_publish"]), note="data + sidecar, locked"),
        Figure("publish", "pack + try_publish", "µs/op", both, c_stat, "C sem_wait/memcpy/sem_post",
               ratios(py["pack+try_publish"], c) if c else None,
               f"<= {TARGET_US:g} µs ({EXCELLENT_US:g} excellent)", both.median <= TARGET_US,
               note="excellent" if both.median <= EXCELLENT_US else ""),
    ]
    if c_stat is not None:
        figs.append(Figure("publish", "C sem_wait/memcpy/sem_post", "µs/op", c_stat, note="gcc -O2, same size"))
    return figs


async def run(quick: bool) -> list[Figure]:
    """The benchmark (synchronous work: nothing else runs on the loop meanwhile)."""
    return run_sync(quick)
