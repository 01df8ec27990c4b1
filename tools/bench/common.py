"""What every benchmark shares: figures with their spread, the machine's description, child processes, /proc."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import platform
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent.parent
_counter = itertools.count()


def suffix() -> str:
    """Unique per process and call: benchmark segments never collide with each other, tests or the demo."""
    return f"bench{os.getpid()}_{next(_counter)}"


# ---------------------------------------------------------------------------------------------------------------
# figures


@dataclass(frozen=True, slots=True)
class Stat:
    """The median of repeated measurements and their spread (min, max): the machine is shared and noisy."""

    median: float
    low: float
    high: float
    n: int

    @classmethod
    def of(cls, samples: Sequence[float]) -> Stat:
        """The statistics of at least one sample."""
        if not samples:
            raise ValueError("no samples")
        return cls(statistics.median(samples), min(samples), max(samples), len(samples))


@dataclass(frozen=True, slots=True)
class Figure:
    """One line of the results: a measured value, optionally its baseline, their ratio and the target."""

    bench: str
    name: str
    unit: str
    value: Stat
    baseline: Stat | None = None
    baseline_name: str = ""
    ratio: Stat | None = None
    target: str = ""
    met: bool | None = None
    note: str = ""

    def as_json(self) -> dict[str, Any]:
        """For `--json`: plain dicts, the Stats nested."""
        return asdict(self)


def ratios(values: Sequence[float], baselines: Sequence[float]) -> Stat:
    """Per-repetition ratios (paired: each value over the baseline measured next to it)."""
    return Stat.of([v / b for v, b in zip(values, baselines, strict=True)])


# ---------------------------------------------------------------------------------------------------------------
# the machine


def machine() -> dict[str, Any]:
    """What the figures were measured on: they mean little without it."""
    model = "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    try:
        import pymodbus

        pymodbus_version = str(pymodbus.__version__)
    except ImportError:  # pragma: no cover - a dependency of the package
        pymodbus_version = "missing"
    return {
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "nproc": len(os.sched_getaffinity(0)),
        "cpu": model,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "pymodbus": pymodbus_version,
        "loadavg": [round(x, 2) for x in os.getloadavg()],
        "commit": _commit(),
    }


def _commit() -> str:
    """The repo's commit, `+changes` when gatewayd/ or tools/ differ from it (the figures then describe those)."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "gatewayd", "tools"], cwd=REPO,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (no git)"
    return head + ("+changes" if dirty else "")


# ---------------------------------------------------------------------------------------------------------------
# other processes: CPU time and memory


def cpu_ns(pid: int) -> int:
    """CPU time (user + system, all threads) of process `pid` in ns.

    Read from the process's CPU-time clock (what clock_getcpuclockid(3) returns, computed here as the kernel
    encodes it), which counts in ns; /proc/<pid>/stat counts in 10 ms ticks, too coarse for a 5 s window.
    """
    with contextlib.suppress(OSError):
        return time.clock_gettime_ns(((~pid) << 3) | 2)  # CPUCLOCK_SCHED of the whole process
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime, stime
    return ticks * 1_000_000_000 // os.sysconf("SC_CLK_TCK")


def status_kb(pid: int, key: str) -> int:
    """A `kB` line of /proc/<pid>/status, e.g. VmRSS or VmHWM."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def pss_kb(pid: int) -> int | None:
    """Proportional set size: resident memory with shared pages divided among their users (None if unknown)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    return None


# ---------------------------------------------------------------------------------------------------------------
# child processes


def python_env() -> dict[str, str]:
    """The environment of benchmark children: unbuffered, and the repo importable (for `tools.*`)."""
    path = os.environ.get("PYTHONPATH")
    return {
        **os.environ,
        "PYTHONUNBUFFERED": "1",
        "PYTHONPATH": str(REPO) if not path else f"{REPO}{os.pathsep}{path}",
    }


@contextlib.asynccontextmanager
async def child(*args: str, stdout: int | Any = asyncio.subprocess.PIPE) -> AsyncIterator[asyncio.subprocess.Process]:
    """Run `python args...` from the repo; on leaving, SIGTERM it, wait up to 10 s, then SIGKILL."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, *args, stdout=stdout, stderr=asyncio.subprocess.STDOUT,
        stdin=asyncio.subprocess.DEVNULL, cwd=REPO, env=python_env(),
    )
    try:
        yield proc
    finally:
        await stop(proc)


async def stop(proc: asyncio.subprocess.Process, timeout: float = 10.0) -> int:
    """SIGTERM, a bounded wait, SIGKILL if needed; the exit status."""
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), timeout)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()
    assert proc.returncode is not None
    return proc.returncode


async def read_line(proc: asyncio.subprocess.Process, timeout: float, what: str) -> str:
    """The child's next stdout line within `timeout` s; RuntimeError if it exits or stays silent."""
    assert proc.stdout is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), timeout)
    except TimeoutError:
        raise RuntimeError(f"no {what} within {timeout} s") from None
    if not line:
        raise RuntimeError(f"the child exited ({await proc.wait()}) before printing {what}")
    return line.decode().rstrip("\n")


def tail(path: str | Path, lines: int = 20) -> str:
    """The last lines of a child's log, for an error message (the log's directory is removed afterwards)."""
    try:
        return "\n".join(Path(path).read_text(errors="replace").splitlines()[-lines:])
    except OSError as exc:
        return f"(no log: {exc})"


async def until(cond: Any, timeout: float, what: str) -> None:
    """Poll an async condition every 20 ms until it holds; RuntimeError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(OSError, KeyError, ValueError, TimeoutError):
            if await cond():
                return
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.02)


def standalone(run: Callable[[bool], Awaitable[list[Figure]]], argv: list[str] | None = None) -> int:
    """`python -m tools.bench.NAME [--quick]`: one benchmark alone, printed as a table with the machine."""
    import logging
    import sys

    from gatewayd import logs
    from tools.bench.__main__ import table

    args = sys.argv[1:] if argv is None else argv
    logs.configure(json=False, level=logging.WARNING)
    info = machine()
    figures = asyncio.run(run("--quick" in args))
    print(f"# {info['date']}; {info['nproc']} CPUs ({info['cpu']}), Linux {info['kernel']}, Python "
          f"{info['python']}; commit {info['commit']}; load average at start {info['loadavg']}, at end "
          f"{[round(x, 2) for x in os.getloadavg()]}")
    print(table(figures))
    return 0
