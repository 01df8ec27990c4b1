"""A/B of the daemon's CPU per poll between two checkouts: `python -m tools.bench.ab_overhead OTHER_CHECKOUT [N]`.

For a suspected regression: the daemon of OTHER_CHECKOUT (e.g. `git worktree add /tmp/old <rev>`; run with this
checkout's venv) and of this one, alternating three times on one server farm (`tools.bench.farm`), on the
overhead benchmark's map of N conveyor-shaped devices polled every 10 ms (default 16). Each run: warm-up, then
the daemon's process CPU over 5 s divided by the polls it made. Interleaving puts both under the same machine
noise, which a baseline measured minutes apart does not.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import tempfile
from pathlib import Path

from gatewayd.shm.client import unlink
from tools.bench.common import REPO, child, cpu_ns, read_line, suffix, until
from tools.bench.overhead import _devices, _status, render_map

WINDOW = 5.0


async def one(repo: str, ports: list[int], tmp: Path) -> tuple[float, float]:
    """(µs of daemon CPU per poll, polls/s) of the daemon of checkout `repo`."""
    sfx = suffix()
    sock = str(tmp / f"{sfx}.sock")
    text, names = render_map(ports, sfx, sock)
    map_path = tmp / f"{sfx}.yaml"
    map_path.write_text(text)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(map_path), "--control-socket", sock,
        "--log", "json", cwd=repo, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": repo})
    try:
        async def warm() -> bool:
            try:
                devices = _devices(await _status(sock))
            except OSError:
                return False
            return all(d["polls"] >= 50 and d["state"] == "GOOD" for d in devices.values())

        await until(warm, 30.0, "the daemon to poll every device")
        before, cpu0 = _devices(await _status(sock)), cpu_ns(proc.pid)
        await asyncio.sleep(WINDOW)
        cpu1, after = cpu_ns(proc.pid), _devices(await _status(sock))
    finally:
        proc.terminate()
        await proc.wait()
        for name in names:
            unlink(name)
    polls = sum(after[n]["polls"] - before[n]["polls"] for n in after)
    return (cpu1 - cpu0) / 1000 / polls, polls / WINDOW


async def main(other: str, count: int) -> None:
    with tempfile.TemporaryDirectory(prefix="gatewayd-ab-") as tmpdir:
        async with child("-m", "tools.bench.farm", "--count", str(count), "--lifetime", "600") as farm:
            ports = json.loads(await read_line(farm, 30.0, "the servers' ports"))["ports"]
            await read_line(farm, 30.0, "ready")
            for _ in range(3):
                for name, repo in (("other", other), ("this", str(REPO))):
                    us, rate = await one(repo, ports[:count], Path(tmpdir))
                    print(f"{name:5}  {count} devices  {us:.0f} µs/poll  {rate:.0f} polls/s", flush=True)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 16))
