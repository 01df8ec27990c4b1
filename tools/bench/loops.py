"""Event loops: CPU of gatewayd on the demo map under `--loop asyncio` and `--loop uvloop`.

    python -m tools.bench.loops [--seconds 30] [--reps 3] [--quick]

The demo's simulators as `make demo` starts them (`python -m tools.sim` on free ports with the RS-485 line on
a pty, both CANopen wheel drives behind one slcan pty, the JBD BMS on a pty), a copy of etc/gatewayd.yaml on
them (tools.bench.rss.demo_copy), and as in the demo a held conveyor setpoint and the wheels enabled and driven
at 0.2 m/s (`gatewayctl write ... --hold`). Per repetition each loop gets a fresh daemon; once every device
is GOOD and has polled WARMUP_POLLS times, the daemon's CPU time (user + system, all threads: the process CPU
clock, what utime + stime of /proc/PID/stat count in ticks) is read at the start and the end of the window.
Repetitions interleave the loops, alternating which goes first (A U, U A, A U), so a drift of the shared
machine's load falls on both. Prints each run, then the medians as a table: uvloop against asyncio.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

from gatewayd.config import load
from gatewayd.ctl.control_client import request
from gatewayd.model import Config
from gatewayd.shm.client import unlink
from tools.bench.common import (
    REPO,
    Figure,
    Stat,
    child,
    cpu_ns,
    python_env,
    ratios,
    standalone,
    stop,
    suffix,
    tail,
    until,
)
from tools.bench.rss import demo_copy, demo_sims

WARMUP_POLLS = 20  # of each device, before the window opens
LOOPS = ("asyncio", "uvloop")


def _segment(config: Config, start: str, end: str = "") -> str:
    return next(s.name for _, s in config.segments() if s.name.startswith(start) and s.name.endswith(end))


async def _gatewayctl(map_path: Path, *args: str) -> int:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gatewayd.ctl.main", "--config", str(map_path), *args,
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL)
    return await asyncio.wait_for(proc.wait(), 30.0)


async def _enable_wheels(map_path: Path, ctl: str) -> None:
    """Pulse the drives' enable false -> true (a once field acts on the edge), as tools/demo.sh does."""
    async def enabled() -> bool:
        await _gatewayctl(map_path, "write", ctl, "enable=false")
        return await _gatewayctl(map_path, "write", ctl, "enable=true") == 0

    await until(enabled, 30.0, "the wheel drives to take the enable")


Status = Callable[[], Awaitable[dict[str, Any]]]
HEALTH = "gatewayd_health_bench"  # + the run's suffix: the benchmark's health segment


@contextlib.asynccontextmanager
async def warm_demo(tmp: Path, ports: dict[str, int], daemon_args: tuple[str, ...] = (),
                    checkout: Path | None = None, extra_map: str = "",
                    health: bool | None = True) -> AsyncIterator[tuple[asyncio.subprocess.Process, Status]]:
    """A gatewayd on a fresh demo copy, its wheels enabled and both holds running, every device GOOD and warm:
    (the daemon's process, its status); stopped and its segments removed on leaving. `checkout`: run the
    daemon of that tree (cwd and PYTHONPATH) instead of this one's. `extra_map`: YAML appended to the map
    (more top-level sections, e.g. `metrics:`). `health`: the health segment on, under a name of its own (the
    product's default, as the demo runs), or off (`gateway.health.enabled: false`); None leaves the map's
    `gateway:` section as it is (for a checkout older than the health segment)."""
    sfx = suffix()
    map_path = tmp / f"{sfx}.yaml"
    text = demo_copy(ports, str(tmp / "rs485"), sfx, tmp)
    if health is not None:
        setting = f"{{segment: {HEALTH}{sfx}}}" if health else "{enabled: false}"
        text = text.replace("\ngateway:\n", f"\ngateway:\n  health: {setting}\n", 1)
    map_path.write_text(text + extra_map)
    config = load(map_path)
    socket = str(tmp / f"{sfx}.sock")
    log = open(tmp / f"{sfx}.log", "wb")  # noqa: SIM115 - closed below, after the child is gone
    env = {**python_env(), "STATE_DIRECTORY": str(tmp)}
    if checkout is not None:
        env["PYTHONPATH"] = str(checkout)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(map_path), "--control-socket", socket,
        "--log", "json", *daemon_args, cwd=checkout or REPO, env=env, stdin=asyncio.subprocess.DEVNULL,
        stdout=log, stderr=asyncio.subprocess.STDOUT)
    try:
        async def status() -> dict[str, Any]:
            if proc.returncode is not None:
                raise RuntimeError(f"gatewayd exited {proc.returncode}:\n{tail(log.name)}")
            reply: dict[str, Any] = (await request(socket, "status"))["status"]
            return reply

        async def answering() -> bool:
            return bool(await status())

        await until(answering, 60.0, "gatewayd to answer")
        await _enable_wheels(map_path, _segment(config, "wheel", "_ctl"))
        holds = (("write", _segment(config, "conveyor_cmd"), "speed_setpoint=1.2", "--hold"),
                 ("write", _segment(config, "wheel", "_cmd"), "linear=0.2", "angular=0.0", "--hold"))
        async with contextlib.AsyncExitStack() as stack:
            for hold in holds:
                await stack.enter_async_context(
                    child("-m", "gatewayd.ctl.main", "--config", str(map_path), *hold,
                          stdout=asyncio.subprocess.DEVNULL))

            async def warm() -> bool:
                devices = (await status())["devices"]
                return all(d["polls"] >= WARMUP_POLLS and d["state"] == "GOOD" for d in devices.values())

            await until(warm, 60.0, "every demo device GOOD")
            yield proc, status
    finally:
        await stop(proc)
        log.close()
        for _, segment in config.segments():
            unlink(segment.name)
        unlink(f"{HEALTH}{sfx}")


async def measure(tmp: Path, ports: dict[str, int], loop: str, seconds: float) -> tuple[float, str]:
    """(CPU seconds per wall second, the loop the daemon reported) of gatewayd on a demo copy under `loop`."""
    async with warm_demo(tmp, ports, ("--loop", loop)) as (proc, status):
        reported = str((await status())["loop"])
        cpu0, wall0 = cpu_ns(proc.pid), time.monotonic()
        await asyncio.sleep(seconds)  # the measuring window: the daemon runs, we only read its clock
        cpu1, wall1 = cpu_ns(proc.pid), time.monotonic()
        await status()  # still alive at the end of the window
    return (cpu1 - cpu0) / 1e9 / (wall1 - wall0), reported


async def run_loops(seconds: float, reps: int) -> list[Figure]:
    """The benchmark: one set of simulators, reps × (a daemon per loop), interleaved."""
    cpu: dict[str, list[float]] = {name: [] for name in LOOPS}
    with tempfile.TemporaryDirectory(prefix="gatewayd-bench-loops-") as tmpdir:
        tmp = Path(tmpdir)
        async with demo_sims(tmp, "--speed", "60") as ports:
            for rep in range(reps):
                for name in LOOPS if rep % 2 == 0 else LOOPS[::-1]:
                    share, reported = await measure(tmp, ports, name, seconds)
                    if reported != name:
                        raise RuntimeError(f"--loop {name} but the daemon reports {reported}")
                    cpu[name].append(share * 100)
                    print(f"  rep {rep + 1} {name}: {share * 100:.2f} % of a CPU over {seconds:g} s",
                          file=sys.stderr, flush=True)
    base, uv = cpu["asyncio"], cpu["uvloop"]
    return [Figure("loops", f"gatewayd CPU, demo map, --loop uvloop ({seconds:g} s windows)", "%", Stat.of(uv),
                   Stat.of(base), "--loop asyncio", ratios(uv, base),
                   note=f"runs: uvloop {[round(x, 2) for x in uv]}, asyncio {[round(x, 2) for x in base]}")]


async def run(quick: bool) -> list[Figure]:
    """`--quick`: one 5 s window per loop (a smoke run); else the command line's (default 3 × 30 s)."""
    if quick:
        return await run_loops(5.0, 1)
    seconds, reps = 30.0, 3
    argv = sys.argv[1:]
    if "--seconds" in argv:
        seconds = float(argv[argv.index("--seconds") + 1])
    if "--reps" in argv:
        reps = int(argv[argv.index("--reps") + 1])
    return await run_loops(seconds, reps)


if __name__ == "__main__":
    sys.exit(standalone(run))
