"""The systemd side: the unit verifies with systemd-analyze and scores <= 2.0 on its security check; the daemon
speaks sd_notify (READY, WATCHDOG, STOPPING)."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.rig import REPO, Rig, until
from tools.sim.server import SimServer

UNIT = REPO / "systemd" / "gatewayd.service"


def _render(tmp_path: Path, exec_path: str, unit_text: str | None = None) -> Path:
    text = (unit_text or UNIT.read_text()).replace("/opt/gatewayd/venv/bin/gatewayd", exec_path)
    out = tmp_path / "gatewayd.service"
    out.write_text(text)
    return out


def _verify(unit: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60,
                          check=False)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze (tools/deps.sh)")
def test_unit_verifies_and_says_what_we_rely_on(tmp_path: Path) -> None:
    """systemd-analyze verify accepts the unit (ExecStart at a real gatewayd); a broken copy is rejected."""
    gatewayd = Path(sys.executable).with_name("gatewayd")
    assert gatewayd.exists(), "install the package into this venv (make test does)"
    result = _verify(_render(tmp_path, str(gatewayd)))
    assert result.returncode == 0, result.stderr
    assert "Unknown" not in result.stderr, result.stderr
    text = UNIT.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "RestartPreventExitStatus=78",
                 "RuntimeDirectory=gatewayd", "StateDirectory=gatewayd", "ProtectSystem=strict", "ProtectHome=yes",
                 "PrivateTmp=yes", "NoNewPrivileges=yes", "ReadWritePaths=/dev/shm", "RemoveIPC=no",
                 "SupplementaryGroups=dialout", "User=", "Before=ros.service"):
        assert line in text, line
    # The check can fail: a misspelt key and a missing binary are reported.
    broken = _render(tmp_path, "/nonexistent/gatewayd", text.replace("WatchdogSec=", "WatchdogSecc="))
    bad = _verify(broken)
    assert bad.returncode != 0 or "Unknown key" in bad.stderr


# The hardening of issue 12 §5; without these lines the unit is the one before it (systemd-analyze gave it 3.8).
HARDENING = ("PrivateMounts=", "DevicePolicy=", "DeviceAllow=", "ProtectProc=", "ProcSubset=", "RestrictRealtime=",
             "IPAddressDeny=", "IPAddressAllow=", "SystemCallFilter=", "SystemCallErrorNumber=")
EXPOSURE = re.compile(r"Overall exposure level for \S+: (\d+\.\d+)")


def _exposure(unit: Path) -> float:
    """`systemd-analyze security --offline=true`'s overall exposure of a unit file (0 safest, 10 worst)."""
    result = subprocess.run(["systemd-analyze", "security", "--offline=true", str(unit)], capture_output=True,
                            text=True, timeout=60, check=False)
    found = EXPOSURE.search(result.stdout + result.stderr)
    assert found, result.stdout + result.stderr
    return float(found.group(1))


@pytest.mark.timeout(120)
@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze (tools/deps.sh)")
def test_unit_exposure_is_at_most_2(tmp_path: Path) -> None:
    """The unit's security exposure is <= 2.0; the same unit without the hardening lines scores above 2.0."""
    gatewayd = str(Path(sys.executable).with_name("gatewayd"))
    hardened = _exposure(_render(tmp_path, gatewayd))
    assert hardened <= 2.0, hardened
    text = UNIT.read_text()
    for key in HARDENING:
        assert f"\n{key}" in text, key
    old = "".join(line for line in text.splitlines(keepends=True) if not line.startswith(HARDENING))
    (tmp_path / "old").mkdir()
    before = _exposure(_render(tmp_path / "old", gatewayd, old))
    assert before > 2.0, before
    assert _verify(_render(tmp_path, gatewayd)).returncode == 0


MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms}}
devices:
  d:
    bus: plc
    poll: 50ms
    segments:
      n_{sfx}:
        direction: to_ros
        fields:
          v: {{type: UINT, from: {{holding: 0}}}}
"""


async def test_sd_notify_ready_watchdog_stopping(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With NOTIFY_SOCKET and WATCHDOG_USEC set, gatewayd sends READY=1, STATUS=, WATCHDOG=1 and STOPPING=1."""
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", sock_path)
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # asks for a ping every 200 ms
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    received: list[str] = []

    def drain() -> str:
        while True:
            try:
                received.append(sock.recv(4096).decode())
            except BlockingIOError:
                return "\n".join(received)

    try:
        async with SimServer() as plc:
            rig = Rig(tmp_path, MAP, plc=plc.port)
            async with rig:
                await until(lambda: "READY=1" in drain(), what="READY=1")
                await until(lambda: drain().count("WATCHDOG=1") >= 2, 5.0, "watchdog pings")
                assert "STATUS=" in drain()
                assert await rig.stop() == 0
                await until(lambda: "STOPPING=1" in drain(), what="STOPPING=1")
    finally:
        sock.close()
    assert os.environ["NOTIFY_SOCKET"] == sock_path


SLOW = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms}}
devices:
  d:
    bus: plc
    poll: 50ms
    timeout: 2s
    segments:
      n_{sfx}:
        direction: to_ros
        fields:
          v: {{type: UINT, from: {{holding: 0}}}}
          w: {{type: UINT, from: {{input: 0}}}}
          x: {{type: BOOL, from: {{coil: 0}}}}
"""


async def test_watchdog_fed_through_long_device_timeouts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A device whose cycle takes its full (long) timeout on every request is alive, not hung: pings go on."""
    sock_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    sock.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", sock_path)
    monkeypatch.setenv("WATCHDOG_USEC", "400000")
    pings: list[float] = []

    def drain() -> int:
        while True:
            try:
                if b"WATCHDOG=1" in sock.recv(4096):
                    pings.append(asyncio.get_running_loop().time())
            except BlockingIOError:
                return len(pings)

    try:
        async with SimServer() as plc, Rig(tmp_path, SLOW, plc=plc.port) as rig:
            await until(lambda: drain() >= 2, 5.0, "watchdog pings")
            plc.delay = 1.9  # three requests of 1.9 s: a 5.7 s cycle, inside the device's 2 s timeout each
            start = asyncio.get_running_loop().time()
            count = drain()
            await until(lambda: drain() > count + 10 and asyncio.get_running_loop().time() - start > 7.0, 10.0,
                        "pings through two slow cycles")
            gaps = [b - a for a, b in zip(pings[count:], pings[count + 1:], strict=False)]
            assert max(gaps) < 1.0, gaps
            assert (await rig.status())["devices"]["d"]["timeouts"] == 0
            plc.delay = 0.0
    finally:
        sock.close()
