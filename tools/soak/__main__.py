"""`python -m tools.soak --minutes N [--out FILE.json] [--map MAP]`: run the demo's devices and gatewayd for N
minutes and report what held (docs/reliability.md).

Every second: the daemon's RSS, open descriptors and CPU. Throughout: a reader of every to_ros segment, a
writer of conveyor commands with their latencies, and every `--fault-every` s one fault in rotation. At the
end: a table, the JSON summary (`--out`), and exit status 1 when anything did not hold (tools/soak/report.py).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.soak import probes, report
from tools.soak.command import Commander
from tools.soak.faults import Faults
from tools.soak.procs import Stack, stack
from tools.soak.watch import Watcher

MAX_MINUTES = 24 * 60  # a bound on every run: a soak is a measurement, not a service
READ_EVERY = 0.05  # s between two reads of every to_ros segment (the fastest demo device polls every 50 ms)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    span = parser.add_mutually_exclusive_group(required=True)
    span.add_argument("--minutes", type=float)
    span.add_argument("--seconds", type=float)
    parser.add_argument("--out", type=Path, help="write the JSON summary here (and gatewayd's log beside it)")
    parser.add_argument("--map", type=Path, help="run this map as it is (default: a private copy of the demo map)")
    parser.add_argument("--daemon-arg", action="append", default=[], metavar="ARG",
                        help="add ARG to gatewayd's command line (repeatable), e.g. --daemon-arg=--loop=asyncio")
    parser.add_argument("--rate", type=float, default=5.0, help="commands per second (default 5)")
    parser.add_argument("--verify-every", type=int, default=10, help="read every Nth APPLIED value back")
    parser.add_argument("--fault-every", type=float, default=20.0, help="s between faults (0: none)")
    parser.add_argument("--max-rss-growth", type=float, default=10.0, help="MB (default 10)")
    parser.add_argument("--max-fd-growth", type=int, default=0, help="descriptors (default 0)")
    args = parser.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else args.minutes * 60
    if not 0 < seconds <= MAX_MINUTES * 60:
        parser.error(f"the run must last more than 0 s and at most {MAX_MINUTES} minutes")
    args.duration = seconds
    return args


async def _sampler(s: Stack, series: probes.ProcSeries, stop: asyncio.Event) -> None:
    """Once a second: /proc of the daemon; a daemon that exits ends the soak."""
    while not stop.is_set():
        if s.daemon.returncode is not None:
            stop.set()
            return
        try:
            series.add(probes.sample(s.daemon.pid, time.monotonic()))
        except OSError:  # gone between the check and the read
            stop.set()
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), 1.0)


async def _reader(watcher: Watcher, stop: asyncio.Event) -> None:
    while not stop.is_set():
        watcher.poll()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), READ_EVERY)


async def soak(args: argparse.Namespace) -> dict[str, Any]:
    """The whole run: the stack up, the measurements for `args.duration` s, everything down; the summary."""
    started_wall = time.time()
    with tempfile.TemporaryDirectory(prefix="gatewayd-soak-") as tmp:
        async with stack(Path(tmp), args.map, args.daemon_arg) as s:
            print(f"soak running: gatewayd pid {s.daemon.pid}, map {s.map_path}, for {args.duration:g} s",
                  flush=True)
            stop = asyncio.Event()
            series = probes.ProcSeries()
            watcher = Watcher(s.config)
            commander = Commander(s.config, rate=args.rate, verify_every=args.verify_every)
            started = time.monotonic()
            faults = Faults(s, watcher, started)
            no_more_faults = asyncio.Event()
            tasks = [asyncio.create_task(_sampler(s, series, stop)), asyncio.create_task(_reader(watcher, stop)),
                     asyncio.create_task(commander.run(stop))]
            injecting = asyncio.create_task(
                faults.run(no_more_faults, args.fault_every, min(3.0, args.fault_every), started + args.duration)
            )
            try:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), args.duration)  # set early only if the daemon exits
                no_more_faults.set()  # a fault under way is finished and judged while everything still runs
                await asyncio.wait_for(injecting, 30.0)
                stop.set()
                await asyncio.wait_for(asyncio.gather(*tasks), 30.0)
            finally:
                for task in [*tasks, injecting]:
                    task.cancel()
                watcher.close_all()
            exit_code = s.daemon.returncode  # before the stack stops it: None while it ran the whole time
            elapsed = time.monotonic() - started
        log_tail = report.log_problems(s.log)  # the whole log, the daemon's stopping lines included
        if args.out is not None:
            shutil.copyfile(s.log, args.out.with_suffix(".gatewayd.log"))
    summary = report.build(args, started_wall, elapsed, series, watcher, commander.stats, faults.outcomes,
                           exit_code, log_tail)
    summary["run_dir"] = tmp
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Run, print the table, write --out; 0 when everything held, 1 when not, 130 on Ctrl-C/SIGTERM."""
    import logging

    from gatewayd import logs

    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    logs.configure(json=False, level=logging.WARNING)
    args = _parse(argv)
    # SIGINT even when started in the background of a script (which ignores it), and SIGTERM: both stop the soak
    # like Ctrl-C, everything cleaned up.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        summary = asyncio.run(soak(args))
    except KeyboardInterrupt:
        print("soak interrupted: processes stopped, segments removed", file=sys.stderr)
        return 130
    except RuntimeError as exc:  # the stack did not come up: nothing was measured
        print(f"soak could not start: {exc}", file=sys.stderr)
        return 2
    print(report.table(summary))
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["held"] else 1


if __name__ == "__main__":
    sys.exit(main())
