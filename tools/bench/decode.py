"""Decode per poll: the runtime's compiled decoders against the codec's generic walk, on the demo map's devices.

    python -m tools.bench.decode [--quick]

For every register device of etc/gatewayd.yaml (the conveyor, the HC10, the RS-485 I/O module and zones), one
poll's decode is every to_ros field read from a register image: `gatewayd.codecs.modbus.decoder(field)`, built
once (what gatewayd/runtime/registers.py calls every poll: scalars, arrays element by element, structs, strings
and register bits without the per-poll type walk), against `decode(field, image)` (the generic walk over the
type, the baseline), interleaved in each repetition on the same image; CPU µs per poll, medians of the
repetitions. The two are checked to read the same values first.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable

from gatewayd.codecs.modbus import RegisterImage, decode, decoder
from gatewayd.config import load
from gatewayd.model import Field, Table, Value
from tools.bench.common import REPO, Figure, Stat, ratios, standalone

FULL = (7, 3000)  # repetitions, polls per repetition
QUICK = (1, 50)


def _cpu_us_per(polls: int, poll: Callable[[], object]) -> float:
    start = time.process_time_ns()
    for _ in range(polls):
        poll()
    return (time.process_time_ns() - start) / 1000 / polls


async def run(quick: bool) -> list[Figure]:
    """Per device: compiled decoders vs the generic decode, µs per poll."""
    reps, polls = QUICK if quick else FULL
    config = load(REPO / "etc" / "gatewayd.yaml")
    rng = random.Random(11)
    image: RegisterImage = {(t, a): rng.randrange(0, 2 if t.is_bits else 65536) for t in Table for a in range(512)}
    out: list[Figure] = []
    for device in config.devices:
        fields = [f for s in device.segments for f in s.fields if f.source is not None]
        if not fields:
            continue
        compiled = [decoder(f) for f in fields]

        def fast(compiled: list[Callable[[RegisterImage], Value]] = compiled) -> list[Value]:
            return [d(image) for d in compiled]

        def generic(fields: list[Field] = fields) -> list[Value]:
            return [decode(f, image) for f in fields]

        if repr(fast()) != repr(generic()):
            raise RuntimeError(f"{device.name}: the compiled decoders read other values than decode")
        ours: list[float] = []
        base: list[float] = []
        for rep in range(reps):
            for which in ((fast, ours), (generic, base)) if rep % 2 == 0 else ((generic, base), (fast, ours)):
                which[1].append(_cpu_us_per(polls, which[0]))
        out.append(Figure("decode", f"{device.name}: {len(fields)} fields, decode per poll", "µs/poll",
                          Stat.of(ours), Stat.of(base), "generic decode", ratios(ours, base),
                          note="in-process, one register image"))
    return out


if __name__ == "__main__":
    raise SystemExit(standalone(run))
