"""gatewayd end to end: a real daemon process, real pymodbus servers, gcc-built robin_bridge-style C peers."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from gatewayd.codegen.header import render_header
from gatewayd.model import Encoding, Register, Table
from gatewayd.shm.layout import layout_of
from tests import cpeer
from tests.rig import REPO, Rig, until
from tools.sim.server import SimServer

pytestmark = pytest.mark.skipif(not cpeer.gcc_available(), reason="needs gcc for the C peers")

MAP = """
gateway:
  shm: {{mode: "0660", group: null, lock_timeout: 50ms}}
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {plc}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
  other: {{kind: modbus_tcp, host: 127.0.0.1, port: {other}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          part_present:   {{type: BOOL,  from: {{coil: 0}}}}
          belt_speed:     {{type: REAL,  from: {{holding: 10, encoding: float32, word_order: big}}, unit: m/s}}
          parts_count:    {{type: UDINT, from: {{input: 4, encoding: uint32}}}}
          temperature:    {{type: LREAL, from: {{holding: 20, encoding: int16}}, scale: 0.1, offset: -40, unit: degC}}
          label:          {{type: "STRING[16]", from: {{holding: 30, count: 8}}}}
      cmd_{sfx}:
        direction: to_device
        deadman: {deadman}
        fields:
          packing_done:   {{type: BOOL, to: {{coil: 5}}, once: true, safe: false}}
          pulse:          {{type: BOOL, to: {{coil: 6}}, once: true}}
          speed_setpoint: {{type: REAL, to: {{holding: 40, encoding: float32}}, min: 0, max: 2.5,
                           on_range: clamp, safe: 0}}
          mode:           {{type: UINT, to: {{holding: 50}}, min: 0, max: 3, on_range: refuse}}
          hold:           {{type: BOOL, to: {{coil: 7}}, safe: true}}
  meter:
    bus: other
    unit_id: 1
    poll: 50ms
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          energy: {{type: UDINT, from: {{input: 0, encoding: uint32}}}}
"""

BELT = Register(Table.HOLDING, 10, Encoding.FLOAT32)
COUNT = Register(Table.INPUT, 4, Encoding.UINT32)
TEMP = Register(Table.HOLDING, 20, Encoding.INT16)
LABEL = Register(Table.HOLDING, 30, Encoding.STRING, count=8)
SETPOINT = Register(Table.HOLDING, 40, Encoding.FLOAT32)
MODE = Register(Table.HOLDING, 50, Encoding.UINT16)
PART = Register(Table.COIL, 0, Encoding.BIT)
PACKING = Register(Table.COIL, 5, Encoding.BIT)
PULSE = Register(Table.COIL, 6, Encoding.BIT)
HOLD = Register(Table.COIL, 7, Encoding.BIT)
ENERGY = Register(Table.INPUT, 0, Encoding.UINT32)


@pytest.fixture
async def servers():
    async with SimServer() as plc, SimServer() as other:
        yield plc, other


def _rig(tmp_path: Path, servers: tuple[SimServer, SimServer], deadman: str = "300ms") -> Rig:
    plc, other = servers
    return Rig(tmp_path, MAP, plc=plc.port, other=other.port, deadman=deadman)


async def _peer(rig: Rig, tmp_path: Path, base: str) -> Path:
    """Build the C peer off the loop (gcc takes longer than the daemon's request timeout)."""
    header = tmp_path / "structs.h"
    header.write_text(render_header(rig.config))
    segment = next(s for _, s in rig.config.segments() if s.name == rig.name(base))
    return await asyncio.to_thread(cpeer.build_peer, tmp_path, header, layout_of(segment))


async def at(server: SimServer, register: Register, value: object) -> bool:
    """Whether the server's register holds `value` now."""
    return await server.get(register) == value


def _good(rig: Rig, device: str, base: str, after: int = 0) -> bool:
    seg = rig.segment(device, base)
    return bool(seg["quality"] == "GOOD" and seg["seq"] > after)


@pytest.mark.timeout(60)
async def test_values_reach_unmodified_robin_reader_and_daemon_reattaches(tmp_path, servers) -> None:
    """A robin_bridge-style C reader sees the device's values; after it unlinks on exit, the daemon re-creates."""
    plc, _ = servers
    await plc.set(PART, True)
    await plc.set(BELT, 1.25)
    await plc.set(COUNT, 123456)
    await plc.set(TEMP, 650)
    await plc.set(LABEL, "BELT-A")
    async with _rig(tmp_path, servers) as rig:
        peer = await _peer(rig, tmp_path, "state")
        await until(lambda: _good(rig, "conveyor", "state"), what="first GOOD sample")
        path = f"/dev/shm/{rig.name('state')}"
        inode = os.stat(path).st_ino
        fields, raw = cpeer.read_once(peer, rig.name("state"))  # unlinks data + semaphore on exit
        assert fields["part_present"] == "1"
        assert float(fields["belt_speed"]) == 1.25
        assert fields["parts_count"] == "123456"
        assert float(fields["temperature"]) == pytest.approx(25.0)
        assert fields["label"] == "BELT-A"
        # The C reader's bytes are exactly what the layout packs.
        layout = layout_of(rig.config.device("conveyor").segments[0])
        assert layout.unpack(raw)["parts_count"] == 123456
        await until(lambda: os.path.exists(path) and os.stat(path).st_ino != inode, 2.0, "re-created segment")
        await plc.set(COUNT, 7)
        await until(lambda: rig.segment("conveyor", "state")["fields"]["parts_count"]["value"] == 7,
                    what="new values in the re-created segment")
        fields, _ = cpeer.read_once(peer, rig.name("state"), keep=True)
        assert fields["parts_count"] == "7"


@pytest.mark.timeout(60)
async def test_robin_writer_commands_reach_device_clamped_and_refused(tmp_path, servers) -> None:
    """An unmodified ROBIN writer (no sequence) commands by changing content; clamp applies per field, a refusal
    refuses the whole command."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        peer = await _peer(rig, tmp_path, "cmd")
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 1.5, "mode": 2}, keep=True)
        await until(lambda: at(plc, SETPOINT, 1.5), what="setpoint 1.5 at the PLC")
        # The mode is a write of its own (holding 50 is not next to the setpoint's 40-41): it may follow.
        await until(lambda: at(plc, MODE, 2), 2.0, "mode 2 at the PLC")
        cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 9.0, "mode": 2}, keep=True)
        await until(lambda: at(plc, SETPOINT, 2.5), what="setpoint clamped to 2.5")
        await until(lambda: rig.segment("conveyor", "cmd")["result"] == "CLAMPED", what="CLAMPED reported")
        # One refused field refuses the whole command: neither the mode nor the pulse beside it goes out.
        cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 1.0, "mode": 7, "pulse": 1}, keep=True)
        await until(lambda: rig.segment("conveyor", "cmd")["result"] == "REFUSED", what="REFUSED reported")
        assert await plc.get(MODE) == 2  # the refused mode never reached the device
        assert await plc.get(SETPOINT) == 2.5  # nor the setpoint written with it
        assert await plc.get(PULSE) is False  # nor the pulse: a command block never goes out with a hole
        status = await rig.status()
        assert status["devices"]["conveyor"]["segments"][rig.name("cmd")]["deadman"] == "unarmed"


@pytest.mark.timeout(60)
async def test_gatewayctl_write_applies_then_deadman_writes_safe(tmp_path, servers) -> None:
    """gatewayctl write advances the sequence: APPLIED; when it stops advancing, the deadman fires."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        # The fresh command segment was seeded with the safe values the device got first.
        assert rig.segment("conveyor", "cmd")["fields"]["hold"]["value"] is True
        assert await plc.get(HOLD) is True
        rc = await _ctl(rig, "write", rig.name("cmd"), "speed_setpoint=2.0")
        assert rc.returncode == 0, rc.stderr
        assert "APPLIED" in rc.stdout
        assert "hold=True" in rc.stdout  # the whole command is shown, not only the field named
        assert await plc.get(HOLD) is True  # writing one field did not release the hold
        # 300 ms without an advance: safe value 0 goes out.
        await until(lambda: at(plc, SETPOINT, 0.0), 3.0, "deadman safe value")
        status = await rig.status()
        assert status["devices"]["conveyor"]["segments"][rig.name("cmd")]["deadman"] == "fired"
        assert any(e.get("event") == "deadman fired" for e in rig.events())


async def _ctl(rig: Rig, *args: str) -> subprocess.CompletedProcess[str]:
    """Run gatewayctl without blocking the loop that serves the simulated devices."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "gatewayd.ctl.main", "--config", str(rig.map_path), *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=REPO,
    )
    out, err = await asyncio.wait_for(proc.communicate(), 20)
    assert proc.returncode is not None
    return subprocess.CompletedProcess(args, proc.returncode, out.decode(), err.decode())


@pytest.mark.timeout(60)
async def test_hold_keeps_command_against_deadman(tmp_path, servers) -> None:
    """`write --hold` keeps the sequence advancing, so the deadman does not fire while held."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        rc = await _ctl(rig, "write", rig.name("cmd"), "speed_setpoint=1.0", "--hold", "1.0")
        assert rc.returncode == 0, rc.stderr
        # Held for 1 s with a 300 ms deadman; the value stood until release.
        seg = rig.segment("conveyor", "cmd")
        assert seg["writer_seq"] >= 5
        assert not any(e.get("event") == "deadman fired" for e in rig.events())
        await until(lambda: at(plc, SETPOINT, 0.0), 3.0, "safe value after release")


@pytest.mark.timeout(60)
async def test_sigterm_writes_safe_values_and_keeps_segments(tmp_path, servers) -> None:
    """SIGTERM: safe values reach the device, segments stay (never unlinked), exit status 0."""
    plc, _ = servers
    async with _rig(tmp_path, servers, deadman="10s") as rig:
        peer = await _peer(rig, tmp_path, "cmd")
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 1.0}, keep=True)
        await until(lambda: at(plc, SETPOINT, 1.0), what="setpoint at the PLC")
        assert await rig.stop() == 0
        assert await plc.get(SETPOINT) == 0.0
        for base in ("state", "cmd"):
            assert os.path.exists(f"/dev/shm/{rig.name(base)}")
            assert os.path.exists(f"/dev/shm/sem.{rig.name(base)}")
        assert rig.segment("conveyor", "state")["quality"] == "COMM_LOST"


@pytest.mark.timeout(60)
async def test_startup_content_is_not_a_command_and_safe_goes_first(tmp_path, servers) -> None:
    """What a segment holds at startup is not sent; safe values are written before anything else."""
    plc, _ = servers
    rig = _rig(tmp_path, servers)
    # A leftover command from an earlier run, as a ROS node would have left it.
    peer = await _peer(rig, tmp_path, "cmd")
    cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 2.2, "mode": 1}, keep=True)
    await plc.set(SETPOINT, 1.7)
    try:
        async with rig:
            await until(lambda: _good(rig, "conveyor", "state", after=5), what="several polls")
            assert await plc.get(SETPOINT) == 0.0  # the safe value, not the stale 2.2
            assert await plc.get(MODE) == 0
    finally:
        rig.clean()


@pytest.mark.timeout(60)
async def test_server_restart_comm_lost_then_recovery_replays_level_not_once(tmp_path, servers) -> None:
    """A PLC restart: COMM_LOST, then on reconnect safe values, level commands replayed, pulses not."""
    plc, _ = servers
    async with _rig(tmp_path, servers, deadman="30s") as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        assert (await _ctl(rig, "write", rig.name("cmd"), "speed_setpoint=1.5", "pulse=true")).returncode == 0
        assert await plc.get(SETPOINT) == 1.5 and await plc.get(PULSE) is True
        await plc.stop()
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "COMM_LOST", what="COMM_LOST")
        seq_meter = rig.segment("meter", "meter")["seq"]
        await until(lambda: rig.segment("meter", "meter")["seq"] > seq_meter + 5, what="meter keeps polling")
        # The PLC comes back after a power cycle: its outputs are reset.
        await plc.set(SETPOINT, 0.0)
        await plc.set(PULSE, False)
        await plc.start()
        await until(lambda: _good(rig, "conveyor", "state"), 5.0, "GOOD after reconnect")
        await until(lambda: at(plc, SETPOINT, 1.5), what="level setpoint replayed")
        assert await plc.get(PULSE) is False  # a pulse is never replayed
        status = await rig.status()
        assert status["buses"]["plc"]["reconnects"] >= 1
        events = [e["event"] for e in rig.events() if e.get("device") == "conveyor"]
        assert events.count("device failed") == 1  # logged once, not every poll
        assert "device recovered" in events


@pytest.mark.timeout(60)
async def test_exception_response_marks_device_error_and_others_carry_on(tmp_path, servers) -> None:
    """A device answering with an exception code is DEVICE_ERROR; the other device stays GOOD."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        plc.exception_code = 2
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "DEVICE_ERROR", what="DEVICE_ERROR")
        seq = rig.segment("meter", "meter")["seq"]
        await until(lambda: rig.segment("meter", "meter")["seq"] > seq + 3
                    and rig.segment("meter", "meter")["quality"] == "GOOD", what="the other device GOOD and polling")
        plc.exception_code = None
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", what="recovery")


@pytest.mark.timeout(60)
async def test_half_open_server_times_out_without_stalling_others(tmp_path, servers) -> None:
    """A server that accepts but never answers: COMM_LOST by timeout; the other bus keeps its rate."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        plc.set_half_open(True)
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "COMM_LOST", 5.0, "COMM_LOST")
        before = rig.segment("meter", "meter")["seq"]
        await until(lambda: rig.segment("meter", "meter")["seq"] >= before + 10, 2.0, "meter at full rate")
        status = await rig.status()
        assert status["devices"]["conveyor"]["timeouts"] >= 1
        plc.set_half_open(False)
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 5.0, "recovery")


@pytest.mark.timeout(60)
async def test_dead_lock_holder_recovered_and_truncation_repaired(tmp_path, servers) -> None:
    """A peer killed while holding the semaphore costs one lock_timeout; a truncated segment is restored."""
    async with _rig(tmp_path, servers) as rig:
        peer = await _peer(rig, tmp_path, "state")
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        holder = cpeer.start_peer(peer, rig.name("state"), "hold", keep=True)
        holder.kill()
        seq = rig.segment("conveyor", "state")["seq"]
        await until(lambda: rig.segment("conveyor", "state")["seq"] > seq + 3, 3.0, "publishing again")
        status = await rig.status()
        assert status["devices"]["conveyor"]["segments"][rig.name("state")]["lock_recoveries"] >= 1
        path = f"/dev/shm/{rig.name('state')}"
        size = os.path.getsize(path)
        os.truncate(path, 3)
        await until(lambda: os.path.getsize(path) == size, 2.0, "size restored")
        seq = rig.segment("conveyor", "state")["seq"]
        await until(lambda: rig.segment("conveyor", "state")["seq"] > seq, what="publishing after truncation")


@pytest.mark.timeout(60)
async def test_sighup_refuses_bad_map_and_swaps_good_one_without_gap(tmp_path, servers) -> None:
    """SIGHUP: a bad map is refused (old keeps running); a good one restarts only what changed."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "meter", "meter"), what="daemon polling")
        peer = await _peer(rig, tmp_path, "cmd")
        cpeer.write_once(peer, rig.name("cmd"), {"speed_setpoint": 1.5, "hold": 1}, keep=True)
        await until(lambda: at(plc, SETPOINT, 1.5), what="standing command at the PLC")
        good_text = rig.map_path.read_text()
        rig.map_path.write_text(good_text.replace("type: UDINT, from: {input: 0", "type: UDINTT, from: {input: 0"))
        rig.signal(signal.SIGHUP)
        await until(lambda: any("reload refused" in e.get("event", "") for e in rig.events()), what="refusal")
        assert rig.proc is not None and rig.proc.poll() is None
        seq = rig.segment("meter", "meter")["seq"]
        await until(lambda: rig.segment("meter", "meter")["seq"] > seq + 3, what="old map still polling")
        # A good change to the conveyor only: the meter keeps polling without a gap.
        rig.map_path.write_text(good_text.replace("poll: 50ms\n    segments:\n      state", "poll: 40ms\n"
                                                  "    segments:\n      state"))
        rig.signal(signal.SIGHUP)
        await until(lambda: any(e.get("event") == "map reloaded" for e in rig.events()), what="reload")
        reload = next(e for e in rig.events() if e.get("event") == "map reloaded")
        assert reload["kept"] == ["meter"] and reload["restarted"] == ["conveyor"]
        status = await rig.status()
        assert status["devices"]["conveyor"]["poll_ms"] == 40
        await until(lambda: _good(rig, "conveyor", "state"), what="conveyor after restart")
        polls = status["devices"]["conveyor"]["polls"]

        async def polled() -> bool:
            return bool((await rig.status())["devices"]["conveyor"]["polls"] > polls + 5)

        await until(polled, what="polls after the reload")
        assert await plc.get(SETPOINT) == 1.5  # the standing command survived: no safe value, no loss


def test_bad_map_exits_78_with_located_errors(tmp_path) -> None:
    """gatewayd refuses to start on an invalid map: every error with file:line:col, exit 78."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("buses:\n  plc: {kind: modbus_tcp, host: 127.0.0.1}\ndevices:\n  d: {bus: nope, poll: 100}\n")
    rc = subprocess.run([sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(bad)],
                        capture_output=True, text=True, timeout=20, check=False)
    assert rc.returncode == 78
    assert f"{bad}:4:" in rc.stderr and "unknown bus" in rc.stderr
    assert "poll" in rc.stderr and "100ms" in rc.stderr


def test_bad_map_under_json_logging_is_json_lines(tmp_path) -> None:
    """With --log json (the unit's), the map's problems are `map problem` events with their location, and no
    plain-text line reaches the log."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("buses:\n  plc: {kind: modbus_tcp, host: 127.0.0.1}\ndevices:\n  d: {bus: nope, poll: 100}\n")
    rc = subprocess.run([sys.executable, "-m", "gatewayd.runtime.daemon", "--config", str(bad), "--log", "json"],
                        capture_output=True, text=True, timeout=20, check=False)
    assert rc.returncode == 78
    events = [json.loads(line) for line in (rc.stdout + rc.stderr).splitlines() if line.strip()]
    located = [e for e in events if e["event"] == "map problem"]
    assert {(e["line"], e["path"]) for e in located} >= {(4, "devices.d.bus"), (4, "devices.d.poll")}
    assert any(e["event"] == "invalid map, not starting" for e in events)


@pytest.mark.timeout(60)
async def test_slow_device_goes_stale_not_comm_lost(tmp_path, servers) -> None:
    """Answers slower than stale_after (3 polls) but inside the timeout: STALE between samples, never GOOD-but-old."""
    plc, _ = servers
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        plc.delay = 0.25  # per request; the timeout is 300 ms, stale_after 150 ms
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "STALE", 5.0, "STALE")
        seq = rig.segment("conveyor", "state")["seq"]
        await until(lambda: rig.segment("conveyor", "state")["seq"] > seq, 5.0, "slow samples still arrive")
        status = await rig.status()
        assert status["devices"]["conveyor"]["timeouts"] == 0
        plc.delay = 0.0
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 5.0, "GOOD again")


_AS_NOBODY = """
import os, pwd, sys
import gatewayd.runtime.daemon as daemon
import gatewayd.drivers.modbus_tcp, gatewayd.codegen.header, gatewayd.shm.client  # noqa: F401
import pymodbus.client, asyncio.unix_events, json, socket, grp, difflib, decimal  # noqa: F401
user = pwd.getpwnam("nobody")
os.setgroups([])
os.setgid(user.pw_gid)
os.setuid(user.pw_uid)
sys.exit(daemon.main(sys.argv[1:]))
"""


@pytest.mark.timeout(60)
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run the daemon as another user")
async def test_unusable_segment_fails_alone_and_daemon_carries_on(tmp_path, servers) -> None:
    """A 0700 segment another user's robin_bridge created fails with what to do; the rest keeps working."""
    plc, _ = servers
    shared = Path(tempfile.mkdtemp(prefix="gwt-nobody-"))  # tmp_path's parents are closed to other users
    shared.chmod(0o777)
    rig = _rig(shared, servers)
    rig.map_path.chmod(0o644)
    peer = await _peer(rig, tmp_path, "state")
    cpeer.run_peer(peer, rig.name("state"), "read", keep=True)  # root's robin_bridge starts first: 0700
    log = open(shared / "gatewayd.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-c", _AS_NOBODY, "--config", str(rig.map_path), "--control-socket",
                             rig.socket, "--log", "json"], stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
    rig.proc = proc
    try:
        await until(lambda: os.path.exists(rig.socket), 15.0, "control socket")
        await plc.set(COUNT, 99)
        await until(lambda: rig.segment("meter", "meter")["quality"] == "GOOD", what="other segments work")
        status = await rig.status()
        failed = status["devices"]["conveyor"]["segments"][rig.name("state")]
        assert "owned by root with mode 0700" in failed["error"]
        assert "Start gatewayd before the ROS nodes" in failed["error"]
        assert "DEGRADED" in status["summary"]
        # The conveyor's command segment still works: the device task runs without its broken segment.
        await until(lambda: rig.segment("conveyor", "cmd")["quality"] == "GOOD", what="command segment GOOD")
    finally:
        proc.send_signal(signal.SIGTERM)
        await asyncio.wait_for(asyncio.to_thread(proc.wait), 10)
        log.close()
        rig.clean()
        shutil.rmtree(shared, ignore_errors=True)
    assert proc.returncode == 0


@pytest.mark.timeout(90)
async def test_sigterm_mid_request_still_writes_safe_values(tmp_path, servers) -> None:
    """SIGTERM while a slow device is mid-request: the cycle finishes, then the safe values go out (3 runs)."""
    plc, _ = servers
    plc.delay = 0.06
    for _ in range(3):
        async with _rig(tmp_path, servers, deadman="10s") as rig:
            await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
            assert (await _ctl(rig, "write", rig.name("cmd"), "speed_setpoint=1.5")).returncode == 0
            assert await plc.get(SETPOINT) == 1.5
            assert await rig.stop() == 0
            assert await plc.get(SETPOINT) == 0.0, rig.log()
            assert any(e.get("event") == "safe values written" for e in rig.events())


@pytest.mark.timeout(60)
async def test_deadman_expiring_during_outage_is_not_replayed(tmp_path, servers) -> None:
    """The writer goes quiet while the PLC is down: on reconnect the safe value goes out, the old command never."""
    plc, _ = servers
    async with _rig(tmp_path, servers, deadman="300ms") as rig:
        await until(lambda: _good(rig, "conveyor", "state"), what="daemon polling")
        assert (await _ctl(rig, "write", rig.name("cmd"), "speed_setpoint=1.5", "--hold", "0.3")).returncode == 0
        await plc.stop()
        await until(lambda: rig.segment("conveyor", "state")["quality"] == "COMM_LOST", what="COMM_LOST")

        async def fired() -> bool:
            st = await rig.status()
            return bool(st["devices"]["conveyor"]["segments"][rig.name("cmd")]["deadman"] == "fired")

        await until(fired, 3.0, "deadman fired while offline")
        await plc.set(SETPOINT, 9.9)  # a marker: the gateway must overwrite it with the safe value only
        await plc.start()
        await until(lambda: at(plc, SETPOINT, 0.0), 5.0, "safe value after reconnect")
        polls = (await rig.status())["devices"]["conveyor"]["polls"]

        async def later() -> bool:
            return bool((await rig.status())["devices"]["conveyor"]["polls"] > polls + 5)

        await until(later, 3.0, "several polls after reconnect")
        assert await plc.get(SETPOINT) == 0.0


SHARED = """
buses:
  gw: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 200ms, backoff: {{min: 500ms, max: 2s}}}}
devices:
  good:
    bus: gw
    unit_id: 1
    poll: 50ms
    segments:
      g_{sfx}:
        direction: to_ros
        fields: {{v: {{type: UINT, from: {{holding: 0}}}}}}
      gc_{sfx}:
        direction: to_device
        fields: {{sp: {{type: REAL, to: {{holding: 40}}, safe: 0}}}}
  dead:
    bus: gw
    unit_id: 2
    poll: 50ms
    segments:
      d_{sfx}:
        direction: to_ros
        fields: {{v: {{type: UINT, from: {{holding: 0}}}}}}
"""


@pytest.mark.timeout(60)
async def test_dead_unit_on_shared_bus_does_not_disturb_the_healthy_one(tmp_path) -> None:
    """Two units behind one TCP gateway, one mute: the healthy unit stays GOOD and its command is not re-sent."""
    async with SimServer(units=(1, 2)) as gw:
        gw.mute_units = {2}
        async with Rig(tmp_path, SHARED, port=gw.port) as rig:
            await until(lambda: rig.segment("good", "g")["quality"] == "GOOD", what="healthy unit polling")
            assert (await _ctl(rig, "write", rig.name("gc"), "sp=1.5")).returncode == 0
            await until(lambda: rig.segment("dead", "d")["quality"] == "COMM_LOST", 8.0, "dead unit COMM_LOST")
            seq = rig.segment("good", "g")["seq"]
            await until(lambda: rig.segment("good", "g")["seq"] > seq + 20, 5.0, "healthy unit keeps polling")
            status = await rig.status()
            assert status["devices"]["dead"]["timeouts"] >= 1
            events = [e for e in rig.events() if e.get("device") == "good" and e.get("event") == "device failed"]
            assert events == [], events
            assert await gw.get(Register(Table.HOLDING, 40, Encoding.FLOAT32), unit=1) == 1.5
            writes = status["devices"]["good"]["commands"]
            assert writes <= 2, writes  # startup safe value + the command; no safe/replay churn


@pytest.mark.timeout(60)
async def test_gatewayctl_status_text_and_json(tmp_path, servers) -> None:
    """`gatewayctl status` prints each bus and device with its figures; `--json` is the control socket's picture."""
    async with _rig(tmp_path, servers) as rig:
        await until(lambda: _good(rig, "conveyor", "state", after=3), what="daemon polling")
        text = await _ctl(rig, "status", "--socket", rig.socket)
        assert text.returncode == 0, text.stderr
        out = text.stdout
        assert "gatewayd: 2/2 devices good" in out
        assert "bus plc (modbus_tcp): up" in out and "device conveyor on plc: GOOD, poll 50 ms" in out
        assert f"{rig.name('cmd')} (to_device): deadman unarmed (unguarded" in out
        as_json = await _ctl(rig, "status", "--socket", rig.socket, "--json")
        doc = json.loads(as_json.stdout)
        assert doc["devices"]["meter"]["state"] == "GOOD" and doc["buses"]["other"]["up"] is True
