"""tools/soak: a short bounded soak holds and reports its figures; Ctrl-C leaves no process or segment behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gatewayd.config import load
from tests.rig import REPO


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


def _processes_in(folder: str) -> list[str]:
    """Command lines of live processes that name `folder` (the soak's children all do: maps, ptys, socket)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if folder in cmd:
            found.append(f"{pid}: {cmd}")
    return found


def _objects(names: list[str]) -> list[str]:
    shm = set(os.listdir("/dev/shm"))
    return [p for n in names for p in (n, f"{n}.meta", f"sem.{n}") if p in shm]


@pytest.mark.timeout(90)
def test_short_soak_holds_and_reports_its_figures(tmp_path: Path) -> None:
    """22 s with a fault every 3 s: every fault kind tried and held, commands answered and APPLIED at the device,
    RSS/fd/CPU figures present, and afterwards no process or segment of the run left."""
    out = tmp_path / "soak.json"
    run = subprocess.run([sys.executable, "-m", "tools.soak", "--seconds", "22", "--fault-every", "3",
                          "--out", str(out)], cwd=REPO, env=_env(), capture_output=True, text=True, timeout=80,
                         check=False)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads(out.read_text())
    assert summary["held"] and summary["failures"] == [], summary["failures"]
    assert "HELD" in run.stdout and "| RSS MB |" in run.stdout
    proc = summary["process"]
    assert proc["samples"] >= 15
    assert 0 < proc["rss_mb"]["start"] <= proc["rss_mb"]["max"] and proc["rss_mb"]["end"] > 0
    assert proc["fds"]["start"] > 0 and proc["fds"]["max"] >= proc["fds"]["end"] > 0
    assert proc["cpu_percent"]["median"] is not None
    commands = summary["commands"]
    assert commands["answered"] > 0 and commands["unanswered"] == 0
    assert commands["results"] == {"APPLIED": commands["answered"]}
    assert commands["verified_at_device"] > 0 and commands["device_mismatches"] == []
    latency = commands["latency_ms"]
    assert latency["median"] is not None and latency["max"] >= latency["p99"] >= latency["median"] > 0
    assert {f["kind"] for f in summary["faults"]} == {"reload", "status_burst", "unlink", "chmod"}
    assert all(w["samples"] > 0 and w["seq_backwards"] == 0 for w in summary["segments"].values())
    assert _processes_in(summary["run_dir"]) == []
    assert _objects(list(summary["segments"])) == []


@pytest.mark.timeout(90)
def test_ctrl_c_stops_everything(tmp_path: Path) -> None:
    """SIGINT once the soak runs: exit 130, the simulators and gatewayd stopped, the map's segments removed."""
    log = tmp_path / "soak.log"
    with log.open("w") as sink:
        proc = subprocess.Popen([sys.executable, "-m", "tools.soak", "--seconds", "60", "--fault-every", "0"],
                                cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=sink, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # blocks until the stack is up (or the soak died)
        assert line.startswith("soak running:"), line + log.read_text()
        map_path = Path(line.split(" map ", 1)[1].split(", for ", 1)[0])
        run_dir = str(map_path.parent)
        names = [s.name for _, s in load(map_path).segments()]
        assert _objects(names), "the segments exist while the soak runs"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=45) == 130, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "interrupted" in log.read_text()
    assert _processes_in(run_dir) == []
    assert _objects(names) == []
    assert not Path(run_dir).exists()
