"""`gatewayd --loop`: the loop asked for runs, status and the ready event say which, a missing uvloop is refused."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gatewayd.ctl.dump import print_status
from gatewayd.model import Table
from tests.rig import REPO, Rig, until

HAVE_UVLOOP = importlib.util.find_spec("uvloop") is not None

MAP = """
gateway:
  shm: {{mode: "0660", group: null}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          parts_count: {{type: UDINT, from: {{input: 4, encoding: uint32}}}}
"""


def _broken_uvloop(tmp_path: Path) -> Path:
    """A directory whose `uvloop` package fails to import, as a wheel built for another Python does."""
    pkg = tmp_path / "shim" / "uvloop"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("raise ImportError('uvloop hidden by the test: no extension module')\n")
    return pkg.parent


def _event(rig: Rig, name: str) -> dict[str, object]:
    return next(e for e in rig.events() if e.get("event") == name)



@pytest.mark.timeout(60)
@pytest.mark.parametrize("loop", ["asyncio", pytest.param("uvloop", marks=pytest.mark.skipif(
    not HAVE_UVLOOP, reason="uvloop is not installed"))])
async def test_loop_asked_for_runs_reloads_and_stops(tmp_path, plc, monkeypatch, capsys, loop) -> None:
    """--loop asyncio|uvloop: that loop in the ready event and status; SIGHUP reloads and SIGTERM stops on it."""
    monkeypatch.setenv("GATEWAYD_TEST_LOOP", loop)
    rig = Rig(tmp_path, MAP, plc=plc.port)
    try:
        await rig.start()
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", what="first poll")
        status = await rig.status()
        assert status["loop"] == loop and status["loop_version"]
        ready = _event(rig, "gatewayd ready")
        assert ready["loop"] == loop and ready["loop_version"] == status["loop_version"]
        print_status(status)
        assert f"  event loop: {loop} {status['loop_version']}" in capsys.readouterr().out.splitlines()

        rig.map_path.write_text(rig.map_path.read_text().replace("poll: 50ms", "poll: 40ms"))
        rig.signal(signal.SIGHUP)
        await until(lambda: any(e.get("event") == "map reloaded" for e in rig.events()), what="the reload")
        status = await rig.status()
        assert status["devices"]["conveyor"]["poll_ms"] == 40 and status["loop"] == loop
        seq = rig.segment("conveyor", "state")["seq"]
        await until(lambda: rig.segment("conveyor", "state")["seq"] > seq + 3, what="polls after the reload")

        assert await rig.stop() == 0
        assert any(e.get("event") == "stopped" for e in rig.events())
    finally:
        if rig.proc is not None and rig.proc.poll() is None:
            await rig.stop()
        rig.clean()


@pytest.mark.timeout(30)
@pytest.mark.skipif(sys.platform != "linux", reason="uvloop is a dependency on Linux only")
async def test_auto_takes_uvloop_when_installed(tmp_path, plc, monkeypatch) -> None:
    """--loop auto (the default) runs uvloop, which pyproject.toml installs on Linux: the suite's default loop."""
    assert HAVE_UVLOOP, "uvloop is a dependency on Linux: `make venv` should have installed it"
    monkeypatch.setenv("GATEWAYD_TEST_LOOP", "auto")
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        assert (await rig.status())["loop"] == "uvloop"


@pytest.mark.timeout(30)
async def test_auto_falls_back_to_asyncio_when_uvloop_does_not_import(tmp_path, plc, monkeypatch) -> None:
    """--loop auto with a uvloop that fails to import runs asyncio's loop, and says so."""
    monkeypatch.setenv("PYTHONPATH", str(_broken_uvloop(tmp_path)))
    monkeypatch.setenv("GATEWAYD_TEST_LOOP", "auto")
    async with Rig(tmp_path, MAP, plc=plc.port) as rig:
        assert (await rig.status())["loop"] == "asyncio"
        assert _event(rig, "gatewayd ready")["loop"] == "asyncio"


@pytest.mark.timeout(30)
def test_uvloop_asked_for_but_missing_exits_64_and_says_why(tmp_path) -> None:
    """--loop uvloop where uvloop cannot be imported: exit 64 (EX_USAGE) with the reason, before anything starts."""
    rig = Rig(tmp_path, MAP, plc=1)  # a valid map: the loop, not the map, is what is refused
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(_broken_uvloop(tmp_path))}
    done = subprocess.run([sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(rig.map_path),
                           "--control-socket", rig.socket, "--loop", "uvloop"],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=20)
    assert done.returncode == 64, done.stderr
    assert "--loop uvloop: uvloop cannot be imported (uvloop hidden by the test" in done.stderr
    assert "--loop asyncio" in done.stderr
    assert not Path(rig.socket).exists()


IP_MAP = """
gateway:
  shm: {{mode: "0660", group: null}}
buses:
  link: {{kind: {kind}, host: 127.0.0.1, port: {port}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  meter:
    bus: link
    unit_id: 1
    poll: 50ms
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          energy: {{type: UINT, from: {{holding: 3}}}}
"""

@pytest.mark.timeout(30)
@pytest.mark.parametrize(("kind", "loop"), [
    ("modbus_rtu_over_tcp", "asyncio"),
    ("modbus_rtu_over_tcp", "uvloop"),  # uvloop's transports are no asyncio.Transport: the driver casts
    ("modbus_udp", "asyncio"),
    ("modbus_udp", "uvloop"),
])
async def test_ip_transports_poll_on_both_loops(tmp_path, monkeypatch, kind, loop) -> None:
    """The drivers on asyncio transports of their own (RTU over TCP, UDP) poll on either loop."""
    from tools.sim.rtu_pymodbus import RtuOverTcpServer, UdpServer

    monkeypatch.setenv("GATEWAYD_TEST_LOOP", loop)
    sim = RtuOverTcpServer(units=(1,), size=16) if kind == "modbus_rtu_over_tcp" else UdpServer(units=(1,), size=16)
    async with sim, Rig(tmp_path, IP_MAP, kind=kind, port=sim.port) as rig:
        await sim.set_words(Table.HOLDING, 3, [4321])
        await until(lambda: rig.segment("meter", "meter")["fields"]["energy"]["value"] == 4321, 10.0,
                    f"a poll over {kind}")
        assert (await rig.status())["loop"] == loop
