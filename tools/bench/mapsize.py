"""Map size: wall time and peak RSS of `gatewayctl validate` on generated maps of 1 MB and 4 MB.

    python -m tools.bench.mapsize [--sizes 1,4] [--reps 3] [--shape devices|extensions] [--repo CHECKOUT]

Each run is a fresh `python -m gatewayd.ctl.main validate MAP` in CHECKOUT (default: this one; give a
`git worktree` of an older commit for the "before" figure); its peak RSS is the child's ru_maxrss from wait4.
Shapes: `devices` is a valid map of many devices of 50 fields each (the realistic large map), `extensions` is
one device plus top-level `x-` keys (the shape that was quadratic). Prints the median and range per size.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent
MB = 1_000_000
ONE_DEVICE = """buses:
  plc: {kind: modbus_tcp, host: plc.local}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
"""


def devices_map(size: int) -> str:
    """A valid map of about `size` bytes: devices d00000... with one segment of 50 REAL fields each."""
    parts = ["buses:\n  plc: {kind: modbus_tcp, host: plc.local}\ndevices:\n"]
    total = len(parts[0])
    n = 0
    while total < size:
        fields = "".join(
            f"          f{i:02d}: {{type: REAL, from: {{input: {2 * i}}}, unit: bar}}\n" for i in range(50)
        )
        device = f"  d{n:05d}:\n    bus: plc\n    segments:\n      s{n:05d}:\n        direction: to_ros\n"
        device += "        fields:\n"
        parts.append(device + fields)
        total += len(device) + len(fields)
        n += 1
    return "".join(parts)


def extensions_map(size: int) -> str:
    """A valid map of about `size` bytes: one device, then top-level `x-` keys."""
    lines = [ONE_DEVICE]
    total = len(ONE_DEVICE)
    n = 0
    while total < size:
        line = f"x-k{n:07d}: value {n}\n"
        lines.append(line)
        total += len(line)
        n += 1
    return "".join(lines)


def measure(repo: Path, path: Path) -> tuple[float, float, int]:
    """Seconds, peak RSS in MB and exit status of one `gatewayctl validate`."""
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "gatewayd.ctl.main", "validate", str(path)],
        cwd=repo,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    return seconds, usage.ru_maxrss / 1024, proc.returncode


def main(argv: list[str] | None = None) -> int:
    """Generate the maps, run each size `reps` times, print medians (and min..max)."""
    parser = argparse.ArgumentParser(prog="python -m tools.bench.mapsize", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1,4", help="map sizes in MB (10**6 bytes), comma-separated")
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--shape", choices=["devices", "extensions"], default="devices")
    parser.add_argument("--repo", type=Path, default=REPO, help="the checkout whose gatewayctl is measured")
    args = parser.parse_args(argv)
    build = devices_map if args.shape == "devices" else extensions_map
    print(f"# {args.shape} maps, {args.reps} run(s) each, checkout {args.repo}")
    with tempfile.TemporaryDirectory() as tmp:
        for mb in (float(s) for s in args.sizes.split(",")):
            path = Path(tmp) / f"map_{mb:g}MB.yaml"
            path.write_text(build(int(mb * MB)))
            runs = [measure(args.repo, path) for _ in range(args.reps)]
            times = [r[0] for r in runs]
            rss = [r[1] for r in runs]
            codes = sorted({r[2] for r in runs})
            print(
                f"{path.stat().st_size / MB:6.2f} MB  time {statistics.median(times):7.2f} s "
                f"({min(times):.2f}..{max(times):.2f})  peak RSS {statistics.median(rss):6.1f} MB "
                f"({min(rss):.1f}..{max(rss):.1f})  exit {','.join(map(str, codes))}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
