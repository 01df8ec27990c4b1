"""The robot: gatewayd's CPU share and wake-ups on the whole demo map, against an earlier checkout in one run.

    python -m tools.bench.robot [--base REV] [--seconds 30] [--reps 3]

The demo's simulators as `make demo` starts them (tools/bench/loops.py: Modbus TCP conveyor and HC10, the
RS-485 line on a pty, both CANopen wheel drives behind one slcan pty, the JBD BMS on a pty), a copy of
etc/gatewayd.yaml on them, a held conveyor setpoint and the wheels enabled and driven at 0.2 m/s. Per
repetition the daemon of each checkout gets a fresh start on the same simulators: this one (its default
loop), and REV (default: the last commit before the board-budget work, 20fec2a) checked out beside it with
`git worktree` and run from there with this venv. Once every device is GOOD and warm, the window opens: CPU
time of the process (all threads) and its context switches (voluntary + involuntary, /proc/PID/status: each
is the process blocking or being preempted, i.e. a wake-up) over the window. Repetitions interleave the two
checkouts, alternating which goes first. Target (issue 11): <= 0.3x the earlier code's CPU.
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tools.bench.common import REPO, Figure, Stat, cpu_ns, ratios, standalone
from tools.bench.loops import warm_demo
from tools.bench.rss import demo_sims

BASE = "20fec2a"  # main before this round's board-budget work (issue 11)


def switches(pid: int) -> int:
    """Voluntary plus involuntary context switches of every thread of process `pid` so far."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            for line in (task / "status").read_text().splitlines():
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    total += int(line.split()[1])
    return total


async def measure(tmp: Path, ports: dict[str, int], checkout: Path, seconds: float) -> tuple[float, float]:
    """(% of a CPU, wake-ups per second) of the daemon of `checkout` on a demo copy."""
    async with warm_demo(tmp, ports, checkout=checkout) as (proc, status):
        cpu0, sw0, wall0 = cpu_ns(proc.pid), switches(proc.pid), time.monotonic()
        await asyncio.sleep(seconds)  # the window: the daemon runs, we only read its counters
        cpu1, sw1, wall1 = cpu_ns(proc.pid), switches(proc.pid), time.monotonic()
        await status()  # still alive at the end of the window
    wall = wall1 - wall0
    return (cpu1 - cpu0) / 1e9 / wall * 100, (sw1 - sw0) / wall


async def run_robot(base: str, seconds: float, reps: int) -> list[Figure]:
    """The benchmark: one set of simulators, reps x (the base's daemon, ours), interleaved."""
    cpu: dict[str, list[float]] = {"base": [], "ours": []}
    wakes: dict[str, list[float]] = {"base": [], "ours": []}
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-robot-") as tmpdir:
        tmp = Path(tmpdir)
        worktree = tmp / "base"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(worktree), base],
                       check=True, capture_output=True)
        try:
            checkouts = {"base": worktree, "ours": REPO}
            async with demo_sims(tmp, "--speed", "60") as ports:
                for rep in range(reps):
                    for name in ("base", "ours") if rep % 2 == 0 else ("ours", "base"):
                        share, rate = await measure(tmp, ports, checkouts[name], seconds)
                        cpu[name].append(share)
                        wakes[name].append(rate)
                        print(f"  rep {rep + 1} {name}: {share:.2f} % of a CPU, {rate:.0f} wake-ups/s over "
                              f"{seconds:g} s", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(worktree)],
                           check=False, capture_output=True)
    ratio = ratios(cpu["ours"], cpu["base"])
    note = f"against {base} in the same run; runs: ours {[round(x, 2) for x in cpu['ours']]}, " \
           f"base {[round(x, 2) for x in cpu['base']]}"
    return [
        Figure("robot", f"gatewayd CPU, whole demo map ({seconds:g} s windows)", "% of a CPU", Stat.of(cpu["ours"]),
               Stat.of(cpu["base"]), base, ratio, target="<= 0.3x", met=ratio.median <= 0.3, note=note),
        Figure("robot", "gatewayd wake-ups (context switches)", "/s", Stat.of(wakes["ours"]), Stat.of(wakes["base"]),
               base, ratios(wakes["ours"], wakes["base"])),
    ]


async def run(quick: bool) -> list[Figure]:
    """`--quick`: one 5 s window each; else the command line's (default 3 x 30 s against BASE)."""
    argv = sys.argv[1:]
    base = argv[argv.index("--base") + 1] if "--base" in argv else BASE
    if quick:
        return await run_robot(base, 5.0, 1)
    seconds = float(argv[argv.index("--seconds") + 1]) if "--seconds" in argv else 30.0
    reps = int(argv[argv.index("--reps") + 1]) if "--reps" in argv else 3
    return await run_robot(base, seconds, reps)


if __name__ == "__main__":
    standalone(run)
