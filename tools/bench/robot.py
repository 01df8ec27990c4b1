"""The robot: gatewayd's CPU share and wake-ups on the whole demo map, against an earlier checkout in one run.

    python -m tools.bench.robot [--base REV] [--seconds 30] [--reps 3]
    python -m tools.bench.robot --metrics [--scrape-every 15] [--seconds 30] [--reps 3]
    python -m tools.bench.robot --health [--seconds 30] [--reps 3]

The demo's simulators as `make demo` starts them (tools/bench/loops.py: Modbus TCP conveyor and HC10, the
RS-485 line on a pty, both CANopen wheel drives behind one slcan pty, the JBD BMS on a pty), a copy of
etc/gatewayd.yaml on them, a held conveyor setpoint and the wheels enabled and driven at 0.2 m/s. Per
repetition the daemon of each checkout gets a fresh start on the same simulators: this one (its default
loop), and REV (default: the last commit before the board-budget work, 20fec2a) checked out beside it with
`git worktree` and run from there with this venv. Once every device is GOOD and warm, the window opens: CPU
time of the process (all threads) and its context switches (voluntary + involuntary, /proc/PID/status: each
is the process blocking or being preempted, i.e. a wake-up) over the window. Repetitions interleave the two
checkouts, alternating which goes first. Target (issue 11): <= 0.3x the earlier code's CPU.

`--metrics` (issue 13) compares this checkout with itself instead: "off", the demo map as it is, against "on",
the same map with `metrics: {listen: 127.0.0.1:PORT}` and `GET /metrics` every `--scrape-every` seconds (15,
the first at the window's start; urllib from this process, off the daemon's CPU clock). Target: <= 1.05x.

`--health` (issue 13) compares this checkout with itself: the health segment on (the default: one status walk
and one pack a second) against `gateway.health.enabled: false`. Reported: the ratio (no target was set; the
metrics' 5 % is the yardstick).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from tools.bench.common import REPO, Figure, Stat, cpu_ns, ratios, standalone
from tools.bench.loops import warm_demo
from tools.bench.rss import demo_sims

BASE = "20fec2a"  # main before this round's board-budget work (issue 11)
SCRAPE_EVERY = 15.0  # seconds between two scrapes with --metrics: Prometheus's default scrape interval


def switches(pid: int) -> int:
    """Voluntary plus involuntary context switches of every thread of process `pid` so far."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            for line in (task / "status").read_text().splitlines():
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    total += int(line.split()[1])
    return total


async def measure(tmp: Path, ports: dict[str, int], checkout: Path, seconds: float,
                  scrape_every: float | None = None, health: bool | None = True) -> tuple[float, float, list[float]]:
    """(% of a CPU, wake-ups per second, the daemon's CPU ms during each scrape) of the daemon of `checkout` on
    a demo copy; with `scrape_every`, its metrics endpoint on and scraped that often through the window."""
    port = _free_port() if scrape_every is not None else None
    extra = f"metrics: {{listen: 127.0.0.1:{port}}}\n" if port is not None else ""
    costs: list[float] = []
    async with warm_demo(tmp, ports, checkout=checkout, extra_map=extra, health=health) as (proc, status):
        cpu0, sw0, wall0 = cpu_ns(proc.pid), switches(proc.pid), time.monotonic()
        if port is None or scrape_every is None:
            await asyncio.sleep(seconds)  # the window: the daemon runs, we only read its counters
        else:
            costs = await _scrapes(port, seconds, scrape_every, proc.pid)
        cpu1, sw1, wall1 = cpu_ns(proc.pid), switches(proc.pid), time.monotonic()
        await status()  # still alive at the end of the window
    wall = wall1 - wall0
    return (cpu1 - cpu0) / 1e9 / wall * 100, (sw1 - sw0) / wall, costs


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _scrape(port: int) -> int:
    """One GET /metrics (never through a proxy from the environment); the body's size."""
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(f"http://127.0.0.1:{port}/metrics", timeout=10.0) as reply:
        if reply.status != 200:
            raise RuntimeError(f"GET /metrics: {reply.status}")
        return len(reply.read())


async def _scrapes(port: int, seconds: float, every: float, pid: int) -> list[float]:
    """Scrape at 0, every, 2 * every, ... s into a window of `seconds`, then wait out the window; the daemon's
    CPU ms from each request's start to its reply (its polling meanwhile included: an upper bound)."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    costs: list[float] = []
    while start + len(costs) * every < start + seconds:
        await asyncio.sleep(max(0.0, start + len(costs) * every - loop.time()))
        before = cpu_ns(pid)
        if await asyncio.to_thread(_scrape, port) < 1000:
            raise RuntimeError("GET /metrics: a body too short to be the demo's metrics")
        costs.append((cpu_ns(pid) - before) / 1e6)
    await asyncio.sleep(max(0.0, start + seconds - loop.time()))
    return costs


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
                        share, rate, _ = await measure(tmp, ports, checkouts[name], seconds,
                                                       health=True if name == "ours" else None)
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


async def run_metrics(seconds: float, reps: int, every: float) -> list[Figure]:
    """`--metrics`: one set of simulators, reps x (this daemon without metrics, with metrics scraped), interleaved."""
    cpu: dict[str, list[float]] = {"off": [], "on": []}
    wakes: dict[str, list[float]] = {"off": [], "on": []}
    costs: list[float] = []
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-robot-") as tmpdir:
        tmp = Path(tmpdir)
        async with demo_sims(tmp, "--speed", "60") as ports:
            for rep in range(reps):
                for name in ("off", "on") if rep % 2 == 0 else ("on", "off"):
                    share, rate, scraped = await measure(tmp, ports, REPO, seconds, every if name == "on" else None)
                    cpu[name].append(share)
                    wakes[name].append(rate)
                    costs += scraped
                    print(f"  rep {rep + 1} metrics {name}: {share:.2f} % of a CPU, {rate:.0f} wake-ups/s over "
                          f"{seconds:g} s", file=sys.stderr, flush=True)
    ratio = ratios(cpu["on"], cpu["off"])
    note = f"metrics on (a scrape every {every:g} s) against off, this checkout; runs: on " \
           f"{[round(x, 2) for x in cpu['on']]}, off {[round(x, 2) for x in cpu['off']]}"
    return [
        Figure("robot", f"gatewayd CPU, demo map, metrics scraped every {every:g} s ({seconds:g} s windows)",
               "% of a CPU", Stat.of(cpu["on"]), Stat.of(cpu["off"]), "metrics off", ratio, target="<= 1.05x",
               met=ratio.median <= 1.05, note=note),
        Figure("robot", "gatewayd wake-ups (context switches), metrics on", "/s", Stat.of(wakes["on"]),
               Stat.of(wakes["off"]), "metrics off", ratios(wakes["on"], wakes["off"])),
        Figure("robot", "gatewayd CPU during one scrape (request to reply, its polling included)", "ms",
               Stat.of(costs), note=f"{len(costs)} scrapes; at one per {every:g} s that is at most "
               f"{Stat.of(costs).median / every / 10:.3f} % of a CPU"),
    ]


async def run_health(seconds: float, reps: int) -> list[Figure]:
    """`--health`: one set of simulators, reps x (this daemon with the health segment off, on), interleaved."""
    cpu: dict[str, list[float]] = {"off": [], "on": []}
    wakes: dict[str, list[float]] = {"off": [], "on": []}
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-robot-") as tmpdir:
        tmp = Path(tmpdir)
        async with demo_sims(tmp, "--speed", "60") as ports:
            for rep in range(reps):
                for name in ("off", "on") if rep % 2 == 0 else ("on", "off"):
                    share, rate, _ = await measure(tmp, ports, REPO, seconds, health=name == "on")
                    cpu[name].append(share)
                    wakes[name].append(rate)
                    print(f"  rep {rep + 1} health {name}: {share:.2f} % of a CPU, {rate:.0f} wake-ups/s over "
                          f"{seconds:g} s", file=sys.stderr, flush=True)
    note = f"health segment on (1 s period) against off, this checkout; runs: on {[round(x, 2) for x in cpu['on']]}" \
           f", off {[round(x, 2) for x in cpu['off']]}"
    return [
        Figure("robot", f"gatewayd CPU, demo map, health segment on ({seconds:g} s windows)", "% of a CPU",
               Stat.of(cpu["on"]), Stat.of(cpu["off"]), "health off", ratios(cpu["on"], cpu["off"]), note=note),
        Figure("robot", "gatewayd wake-ups (context switches), health segment on", "/s", Stat.of(wakes["on"]),
               Stat.of(wakes["off"]), "health off", ratios(wakes["on"], wakes["off"])),
    ]


def _option(argv: list[str], name: str, default: str) -> str:
    return argv[argv.index(name) + 1] if name in argv else default


async def run(quick: bool) -> list[Figure]:
    """`--quick`: one 5 s window each; else the command line's (default 3 x 30 s against BASE, or with
    `--metrics` metrics off against on)."""
    argv = sys.argv[1:]
    seconds, reps = (5.0, 1) if quick else (float(_option(argv, "--seconds", "30")), int(_option(argv, "--reps", "3")))
    if "--health" in argv:
        return await run_health(seconds, reps)
    if "--metrics" in argv:
        return await run_metrics(seconds, reps, float(_option(argv, "--scrape-every", str(SCRAPE_EVERY))))
    return await run_robot(_option(argv, "--base", BASE), seconds, reps)


if __name__ == "__main__":
    if {"-h", "--help"} & set(sys.argv[1:]):
        print(__doc__)
        sys.exit(0)
    standalone(run)
