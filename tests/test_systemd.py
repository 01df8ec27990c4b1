"""The systemd side: the unit verifies with systemd-analyze and scores <= 2.0 on its security check; the daemon
speaks sd_notify (READY, WATCHDOG, STOPPING)."""

from __future__ import annotations

import asyncio
import grp
import os
import re
import shutil
import signal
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


NET_MAP = """
buses:
  plc: {kind: modbus_tcp, host: 192.0.2.10, port: 502}
  meter: {kind: modbus_udp, host: 2001:db8::7, port: 502}
  gateway485: {kind: modbus_rtu_over_tcp, host: io-gateway.cell, port: 4001}
  local: {kind: modbus_tcp, host: localhost, port: 1502}
devices:
  d:
    bus: plc
    poll: 100ms
    segments:
      net_state:
        direction: to_ros
        fields:
          v: {type: UINT, from: {holding: 0}}
zenoh:
  connect: [tcp/198.51.100.20:7447, "tcp/[2001:db8::20]:7447"]
  listen: [tcp/0.0.0.0:7448]
"""


@pytest.mark.timeout(60)
@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze (tools/deps.sh)")
def test_network_dropin_allows_the_maps_hosts_and_verifies(tmp_path: Path) -> None:
    """The generated drop-in allows loopback and each host of the map as one address; unit plus drop-in verify and
    still score <= 2.0; a broken drop-in is reported (so verify did read it)."""
    from gatewayd.config import load
    from gatewayd.ctl import unitnet

    (tmp_path / "gatewayd.yaml").write_text(NET_MAP)
    (tmp_path / "resolv.conf").write_text("nameserver 127.0.0.53\nnameserver 192.0.2.53\n")
    config = load(tmp_path / "gatewayd.yaml")
    names = {"io-gateway.cell": ["192.0.2.77"]}  # an install-time lookup of a name no DNS here knows
    plan = unitnet.plan(config, allow=["10.20.0.0/16"], resolver=lambda host: names.get(host)
                        or unitnet.resolve(host), resolv_conf=tmp_path / "resolv.conf")
    text = unitnet.render(config, plan)
    allowed = {line.split("=", 1)[1] for line in text.splitlines() if line.startswith("IPAddressAllow=")}
    assert allowed == {"localhost", "192.0.2.10/32", "2001:db8::7/128", "192.0.2.77/32", "198.51.100.20/32",
                       "2001:db8::20/128", "192.0.2.53/32", "10.20.0.0/16"}, text
    warnings = "\n".join(plan.warnings)
    assert "io-gateway.cell resolved now to 192.0.2.77" in warnings and "DHCP" in warnings
    assert "listens on tcp/0.0.0.0:7448" in warnings
    unit = _render(tmp_path, str(Path(sys.executable).with_name("gatewayd")))
    dropins = tmp_path / "gatewayd.service.d"
    dropins.mkdir()
    (dropins / unitnet.DROPIN).write_text(text)
    result = _verify(unit)
    assert result.returncode == 0 and unitnet.DROPIN not in result.stderr, result.stderr
    assert _exposure(unit) <= 2.0
    (dropins / unitnet.DROPIN).write_text(text + "IPAddressAllow=192.0.2.300\n")
    assert unitnet.DROPIN in _verify(unit).stderr


@pytest.mark.timeout(30)
def test_unit_network_command_prints_the_dropin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`gatewayctl unit-network MAP --allow NET` prints the drop-in, warnings on stderr; a bad --allow is a usage
    error."""
    from gatewayd.ctl.main import main

    (tmp_path / "gatewayd.yaml").write_text(NET_MAP.replace("io-gateway.cell", "192.0.2.77"))
    assert main(["unit-network", str(tmp_path / "gatewayd.yaml"), "--allow", "203.0.113.0/24"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("# Written by tools/install.sh") and "[Service]" in out
    assert "IPAddressAllow=192.0.2.77/32" in out and "IPAddressAllow=203.0.113.0/24" in out
    assert "warning: zenoh listens on tcp/0.0.0.0:7448" in err
    assert main(["unit-network", str(tmp_path / "gatewayd.yaml"), "--allow", "not-a-net"]) == 64


# --- The syscall filter against what the daemon really calls ---------------------------------------------------

TRACE_MAP = """\
gateway:
  control_socket: {socket}
  shm: {{group: {group}}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms}}
  uart: {{kind: serial, device: "{bms}", baudrate: 9600, timeout: 300ms}}
  can0: {{kind: canopen, interface: slcan, channel: {can}, bitrate: 1000000, timeout: 300ms}}
devices:
  conveyor:
    bus: plc
    poll: 50ms
    segments:
      belt_{sfx}:
        direction: to_ros
        fields:
          speed: {{type: REAL, from: {{holding: 10, encoding: float32}}}}
      belt_cmd_{sfx}:
        direction: to_device
        fields:
          setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5, safe: 0}}
  bms:
    bus: uart
    protocol: jbd
    poll: 200ms
    cells: 4
    temperatures: 2
    segment: bms_{sfx}
    state_file: energy.json
  wheels:
    bus: can0
    profile: diff_drive
    prefix: wheel_{sfx}
    drives: {{left: {{node: 2, eds: drives/servo.eds}}, right: {{node: 3, eds: drives/servo.eds, invert: true}}}}
    wheel_radius: 0.1
    track_width: 0.5
    gear_ratio: 20
    encoder_cpr: 4096
    poll: 50ms
zenoh:
  connect: [tcp/127.0.0.1:{zport}]
  fleet: {{robot: trace_{sfx}}}
"""


def _filter_groups() -> dict[str, list[str]]:
    """`systemd-analyze syscall-filter`: every @group with its members (names and nested @groups)."""
    out = subprocess.run(["systemd-analyze", "syscall-filter"], capture_output=True, text=True, timeout=60,
                         check=True).stdout
    groups: dict[str, list[str]] = {}
    current: list[str] = []
    for line in out.splitlines():
        if line.startswith("@"):
            current = groups.setdefault(line.split()[0], [])
        elif line.strip() and not line.strip().startswith("#") and line.startswith(" "):
            current.append(line.split()[0])
    return groups


def _members(groups: dict[str, list[str]], name: str) -> set[str]:
    if not name.startswith("@"):
        return {name}
    return set().union(*(_members(groups, m) for m in groups[name]))


def _unit_allows() -> set[str]:
    """The system calls the unit's SystemCallFilter= lines let through (allow-lists, less `~` deny-lists)."""
    groups = _filter_groups()
    allowed: set[str] = set()
    denied: set[str] = set()
    for line in UNIT.read_text().splitlines():
        if line.startswith("SystemCallFilter="):
            value = line.split("=", 1)[1]
            target = denied if value.startswith("~") else allowed
            for name in value.lstrip("~").split():
                target |= _members(groups, name)
    assert allowed, "the unit has an allow-list"
    return allowed - denied


# Called, refused by the filter, and harmless: what each caller does when the call fails with EPERM.
REFUSED_OK = {
    "mbind": "OpenBLAS (numpy) asks for node-local memory for its buffers and ignores the result",
}


class TracedRig(Rig):
    """The rig's daemon under `strace -f -c`, every call outside `allowed` failing with EPERM as the unit's
    SystemCallErrorNumber=EPERM makes it; the tracer a detached grandchild (-D), so signals reach gatewayd."""

    def __init__(self, tmp_path: Path, template: str, allowed: set[str], **subs: object) -> None:
        super().__init__(tmp_path, template, **subs)
        self.summary = tmp_path / "strace.txt"
        self.inject = "inject=!" + ",".join(f"?{name}" for name in sorted(allowed)) + ":error=EPERM"

    async def start(self) -> None:
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            ["strace", "-D", "-f", "-c", "-o", str(self.summary), "-e", self.inject, sys.executable, "-m",
             "gatewayd.runtime.daemon", "--config", str(self.map_path), "--control-socket", self.socket,
             "--log", "json"],
            stdout=self._log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}, cwd=REPO)
        await until(self._ready, 60.0, "gatewayd (traced) to answer on its control socket")

    def syscalls(self) -> set[str]:
        """The names in strace's summary table (written when the traced daemon has exited)."""
        names = set()
        for line in self.summary.read_text().splitlines():
            words = line.split()
            if len(words) >= 5 and words[0].replace(".", "").isdigit() and words[-1] != "total":
                names.add(words[-1])
        return names


def _strace_works(tmp_path: Path) -> bool:
    if shutil.which("strace") is None or shutil.which("systemd-analyze") is None:
        return False
    probe = subprocess.run(["strace", "-f", "-c", "-o", str(tmp_path / "probe"), "true"], capture_output=True,
                           timeout=30, check=False)
    return probe.returncode == 0


@pytest.mark.timeout(180)
async def test_syscall_filter_covers_what_the_daemon_calls(tmp_path: Path) -> None:
    """The real daemon (Modbus TCP, a serial BMS on a pty, CANopen over slcan, zenoh; a command, a SIGHUP reload
    and SIGTERM) works with every call outside the unit's SystemCallFilter= failing, and calls none of them but
    the known harmless ones (REFUSED_OK)."""
    if not _strace_works(tmp_path):
        pytest.skip("needs strace able to trace (tools/deps.sh; root or ptrace permission) and systemd-analyze")
    from gatewayd.ctl import write
    from tests.test_canopen_daemon import EDS, start_sim
    from tests.test_zenoh_publisher import Net, free_port
    from tools.sim.bms import Battery, BmsSim

    allowed = _unit_allows()
    (tmp_path / "drives").mkdir()
    shutil.copy(EDS, tmp_path / "drives" / "servo.eds")
    net = Net(free_port())
    net.start_router()
    drives = start_sim(tmp_path / "slcan0")
    rig: TracedRig | None = None
    try:
        async with SimServer() as plc, BmsSim("jbd", tmp_path / "ttyBMS", Battery(cells=4, temperatures=2)):
            rig = TracedRig(tmp_path, TRACE_MAP, allowed, socket=tmp_path / "control.sock", plc=plc.port,
                            bms=tmp_path / "ttyBMS", can=tmp_path / "slcan0", zport=net.port,
                            group=grp.getgrgid(os.getgid()).gr_name)  # shm.group: why @chown stays
            await rig.start()
            segments = [s.name for _, s in rig.config.segments() if s.direction.value == "to_ros"]
            await until(lambda: all(rig is not None and _quality(rig, name) == "GOOD" for name in segments), 60,
                        "every device GOOD")
            cmd = rig.name("belt_cmd")
            assert await asyncio.to_thread(write.run, rig.config, cmd, ["setpoint=1.5"], 10.0) == 0
            rig.signal(signal.SIGHUP)
            await until(lambda: rig is not None and any(e.get("event") == "map reloaded" for e in rig.events()),
                        30, "the reload")
            assert await rig.stop(30.0) == 0
            await until(lambda: rig is not None and "total" in rig.summary.read_text(), 30, "strace's summary")
            called = rig.syscalls()
    finally:
        if rig is not None:
            if rig.proc is not None and rig.proc.poll() is None:
                rig.proc.kill()
            rig.clean()
        drives.terminate()
        drives.wait(10)
        net.stop_router()
    assert len(called) > 30 and called & {"chown", "fchown"}, called  # a real trace; shm.group set with @chown
    assert called - allowed <= set(REFUSED_OK), f"called but filtered out: {sorted(called - allowed - set(REFUSED_OK))}"


def _quality(rig: Rig, segment: str) -> str | None:
    for device in rig.config.devices:
        segs = rig.dump(device.name)["segments"]
        if segment in segs:
            quality: str | None = segs[segment]["quality"]
            return quality
    return None
