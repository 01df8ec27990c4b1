"""`make demo`: the bounded form runs unattended; Ctrl-C on the interactive form leaves nothing behind."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from gatewayd import health
from gatewayd.config import load
from tests.rig import REPO

DEMO_MAP = REPO / "etc" / "gatewayd.yaml"


def _leftovers(with_health: bool = True) -> list[str]:
    """The demo's segments (and its health segment) still in /dev/shm, and its processes still running.

    Before the demo the health segment does not count: its default name is every map's that keeps the default
    (a test's daemon may have left it; the demo's daemon takes it over). After the demo it must be gone too."""
    config = load(DEMO_MAP)
    names = [s.name for _, s in config.segments()] + (list(health.segment_names(config)) if with_health else [])
    shm = set(os.listdir("/dev/shm"))
    left = [n for n in names for p in (n, f"{n}.meta", f"sem.{n}") if p in shm]
    procs = subprocess.run(["pgrep", "-f", "--config etc/gatewayd.yaml"],
                           capture_output=True, text=True, check=False).stdout.split()
    return left + [f"pid {p}" for p in procs]


@pytest.fixture
def demo_free():
    if _leftovers(with_health=False):
        pytest.skip(f"a demo is already running here: {_leftovers(with_health=False)}")
    if not (REPO / ".venv" / "bin" / "gatewayctl").exists():
        pytest.skip("the demo runs from the project's .venv (make builds it)")
    yield
    assert _leftovers() == []


@pytest.mark.timeout(90)
def test_bounded_demo_shows_the_conveyor_and_cleans_up(demo_free) -> None:
    """make demo DEMO_SECONDS=6: the belt reaches the held setpoint, then no process or segment is left."""
    rc = subprocess.run(["make", "-s", "demo", "DEMO_SECONDS=6"], cwd=REPO, capture_output=True, text=True,
                        timeout=80, check=False)
    assert rc.returncode == 0, rc.stdout + rc.stderr
    out = rc.stdout
    assert "device conveyor" in out and "conveyor_state (to_ros): GOOD" in out
    assert "belt_speed    1.2 m/s" in out  # the held setpoint reached the PLC and came back as actual speed
    assert "6/6 devices good" in out  # the BMS, conveyor, hc10, the two RS-485 modules and the CANopen wheels
    assert "bms_state" in out and "cell" in out  # `gatewayctl dump bms` at the end shows the battery table
    # The wheels were enabled and held at 0.2 m/s forward: 2 rad/s on both (the right drive's inversion hidden).
    assert "'operation_enabled'" in out and re.search(r"left_velocity\s+2 rad/s", out), out
    assert "demo stopped" in out


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.timeout(90)
def test_ctrl_c_stops_everything(demo_free, tmp_path: Path) -> None:
    """Ctrl-C (SIGINT to the foreground process group) stops the demo and removes its segments."""
    log = open(tmp_path / "demo.log", "w+")  # noqa: SIM115 - read back below
    # As from a terminal: SIGINT at its default. A suite started in the background of a shell (`make test &`)
    # inherits SIGINT ignored, and a shell or Python started with it ignored never sees a Ctrl-C.
    proc = subprocess.Popen(["make", "-s", "demo"], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + 40
        while "conveyor_state (to_ros): GOOD" not in Path(log.name).read_text():
            assert proc.poll() is None, Path(log.name).read_text()
            assert time.monotonic() < deadline, Path(log.name).read_text()
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:  # say what is still running, and what the demo printed (it stops in ~0.4 s)
            left = subprocess.run(["ps", "-o", "pid,stat,etime,args", "-s", str(proc.pid)], capture_output=True,
                                  text=True, check=False).stdout
            raise AssertionError(f"the demo did not stop within 30 s of Ctrl-C; still running:\n{left}\n"
                                 f"{Path(log.name).read_text()[-3000:]}") from None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "demo stopped" in Path(log.name).read_text()
