"""Run the benchmarks and print a table: `python -m tools.bench [--quick] [--only NAME] [--json [FILE]]`.

`--quick` is a tiny bounded version that only shows the benchmarks still run (tests/test_bench_smoke.py);
its numbers mean little. `--json` adds the machine and every figure as JSON, on stdout or into FILE.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import json
import logging
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import cast

from gatewayd import logs
from tools.bench.common import Figure, Stat, machine

# name -> module; each has `async def run(quick: bool) -> list[Figure]`. Imported only when selected.
BENCHMARKS = {
    "overhead": "tools.bench.overhead",
    "breakdown": "tools.bench.breakdown",
    "decode": "tools.bench.decode",
    "publish": "tools.bench.publish",
    "rss": "tools.bench.rss",
    "rtu": "tools.bench.rtu",
    "can": "tools.bench.can",
    "canopen": "tools.bench.canopen",
    "bms": "tools.bench.bms",
    "zenoh": "tools.bench.zenoh",
    "modbus_request": "tools.bench.modbus_request",
}


def _num(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}" if abs(x) < 1000 else f"{x:.0f}"


def _stat(s: Stat | None, unit: str = "") -> str:
    if s is None:
        return ""
    spread = f" [{_num(s.low)}-{_num(s.high)}]" if s.n > 1 else ""
    return f"{_num(s.median)}{spread}{(' ' + unit) if unit else ''}"


def table(figures: Sequence[Figure]) -> str:
    """Figures as an aligned text table: median [min-max] of the repetitions."""
    rows = [("bench", "figure", "median [min-max]", "baseline", "ratio", "target", "met", "note")]
    for f in figures:
        met = "" if f.met is None else "yes" if f.met else "NO"
        ratio = _stat(f.ratio) + ("x" if f.ratio else "")
        rows.append((f.bench, f.name, _stat(f.value, f.unit), _stat(f.baseline, f.unit), ratio, f.target, met, f.note))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1] for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(line.rstrip() for line in lines)


async def run_all(names: Sequence[str], quick: bool) -> list[Figure]:
    """Run the named benchmarks one after another (never side by side: they would disturb each other)."""
    figures: list[Figure] = []
    for name in names:
        module = importlib.import_module(BENCHMARKS[name])
        bench = cast(Callable[[bool], Awaitable[list[Figure]]], module.run)
        start = time.monotonic()
        print(f"running {name}{' (quick)' if quick else ''} ...", file=sys.stderr, flush=True)
        figures += await bench(quick)
        print(f"  {name} took {time.monotonic() - start:.1f} s", file=sys.stderr, flush=True)
    return figures


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `python -m tools.bench` (and `make bench`); exit status 0, or a traceback on failure."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="a tiny bounded run: checks that they run, no more")
    parser.add_argument("--only", action="append", choices=sorted(BENCHMARKS), metavar="NAME",
                        help=f"run only this benchmark (repeatable): {', '.join(BENCHMARKS)}")
    parser.add_argument("--json", nargs="?", const="-", metavar="FILE", help="also write JSON (stdout if no FILE)")
    args = parser.parse_args(argv)
    logs.configure(json=False, level=logging.WARNING)  # the in-process benchmarks' gatewayd objects log too
    names = [n for n in BENCHMARKS if args.only is None or n in args.only]
    info = machine()
    figures = asyncio.run(run_all(names, args.quick))
    print(f"# {info['date']}; {info['nproc']} CPUs ({info['cpu']}), Linux {info['kernel']}, Python "
          f"{info['python']}, pymodbus {info['pymodbus']}; commit {info['commit']}; load average at start "
          f"{info['loadavg']}")
    print(f"# python -m tools.bench{' --quick' if args.quick else ''}"
          + "".join(f" --only {n}" for n in args.only or ()))
    print(table(figures))
    if args.json is not None:
        text = json.dumps({"machine": info, "quick": args.quick, "figures": [f.as_json() for f in figures]},
                          indent=2)
        if args.json == "-":
            print(text)
        else:
            with open(args.json, "w") as out:
                out.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
