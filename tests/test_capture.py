"""`gatewayctl capture`: a bus's frames taken inside the running daemon and written by gatewayctl, against real
peers — a pymodbus server (Modbus TCP), the RTU simulator on a pty with a corrupt reply injected, and the DBC
charger simulator behind slcan, whose captured command frames are replayed into its own decoder."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import shutil
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from gatewayd import drivers, protocols
from gatewayd.codecs import jbd
from gatewayd.codecs.mbap import encode_adu
from gatewayd.config import load
from gatewayd.ctl.capture import CHECKS, Frame, LineFramer, MbapFramer, capture
from gatewayd.ctl.control_client import open_stream
from gatewayd.ctl.main import main
from gatewayd.drivers.mbap import MbapDriver
from gatewayd.model import Encoding, ModbusRtuBus, ModbusTcpBus, Parity, Register, Table
from gatewayd.protocols.dbc import load_codecs
from gatewayd.runtime.capture import LINE_BYTES, QUEUE_BYTES, QUEUE_LIMIT, Captures, framing, tap_point
from gatewayd.runtime.link import BusLink
from gatewayd.runtime.registers import RegisterBus
from gatewayd.shm import client
from gatewayd.shm.layout import layout_of
from tests.rig import REPO, Rig, until
from tests.test_bms_daemon import BMS_MAP, _battery
from tests.test_dbc_daemon import DBC, spawn_charger
from tools.sim.bms import BmsSim
from tools.sim.charger import Charger
from tools.sim.rtu import RtuSlave
from tools.sim.server import SimServer

pytestmark = pytest.mark.timeout(60)

TCP_MAP = """
buses:
  plc: {{kind: modbus_tcp, host: 127.0.0.1, port: {port}, timeout: 300ms, backoff: {{min: 50ms, max: 200ms}}}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 50ms
    segments:
      state_{sfx}:
        direction: to_ros
        fields:
          speed: {{type: UINT, from: {{holding: 10}}}}
"""

RTU_MAP = """
buses:
  line: {{kind: modbus_rtu, device: "{link}", baudrate: 19200, parity: E, stopbits: 1, timeout: 200ms}}
devices:
  io:
    bus: line
    unit_id: 3
    poll: 50ms
    segments:
      io_{sfx}: {{direction: to_ros, fields: {{v: {{type: UINT, from: {{holding: 0}}}}}}}}
"""

CAN_MAP = """
buses:
  can1: {{kind: can, interface: slcan, channel: "{link}", bitrate: 500000, backoff: {{min: 100ms, max: 300ms}}}}
devices:
  charger:
    bus: can1
    dbc: can/charger.dbc
    poll: 50ms
    segments:
      charger_state_{sfx}: {{direction: to_ros, messages: [ChargerStatus], stale_after: 300ms}}
      charger_cmd_{sfx}:   {{direction: to_device, messages: [ChargerControl], cycle: 100ms, deadman: 30s}}
"""


def hex_log(path: Path) -> tuple[list[str], list[tuple[float, str, str, bytes]]]:
    """The header lines and the (time, direction, check, bytes) of every frame line of a hex log."""
    header, frames = [], []
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            header.append(line)
            continue
        stamp, direction, check, data = line.split(" ", 3)
        frames.append((float(stamp), direction, check, bytes.fromhex(data)))
    return header, frames


async def run_ctl(*argv: str) -> tuple[int, str, str]:
    """`gatewayctl ARGV` in-process (in a thread: it runs its own event loop); exit status, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()

    def call() -> int:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                return main(list(argv))
            except SystemExit as exc:  # argparse's usage errors, as from the command line
                return int(exc.code or 0)

    rc = await asyncio.to_thread(call)
    return rc, out.getvalue(), err.getvalue()


async def test_modbus_tcp_capture_pairs_requests_and_replies_by_transaction_id(tmp_path: Path) -> None:
    """While the daemon polls a pymodbus server, every request and its reply are in the log, paired by the MBAP
    transaction id; the reply carries the register the server holds. Refusals are clear, and the tap is gone
    after the capture."""
    async with SimServer() as plc:
        await plc.set(Register(Table.HOLDING, 10, Encoding.UINT16), 1234)
        async with Rig(tmp_path, TCP_MAP, port=plc.port) as rig:
            await until(lambda: rig.segment("conveyor", "state")["quality"] == "GOOD", 10.0, "a GOOD sample")
            out = tmp_path / "plc.txt"
            task = asyncio.create_task(capture(rig.socket, "plc", 1.0, out, io.StringIO(), io.StringIO()))

            async def running() -> bool:
                return "plc" in (await rig.status())["captures"]["running"]

            await until(running, 5.0, "the capture running")
            # Hostile requests while it runs: a second capture of the bus, an unknown bus, bad seconds.
            for args, code in (({"bus": "plc", "seconds": 1}, "busy"), ({"bus": "nope", "seconds": 1}, "unknown_bus"),
                               ({"bus": "plc", "seconds": 0}, "bad_request"),
                               ({"bus": "plc", "seconds": "1; rm"}, "bad_request"),
                               ({"bus": "plc", "seconds": 10**400}, "bad_request"),
                               ({"bus": "plc", "seconds": float("nan")}, "bad_request"),
                               ({"bus": ["plc"], "seconds": 1}, "unknown_bus")):
                reply, stream = await open_stream(rig.socket, "capture", **args)
                stream.close()
                assert reply["ok"] is False and reply["code"] == code, (args, reply)
            assert await task == 0
            captures = (await rig.status())["captures"]
            assert captures["running"] == {} and captures["served"] == 1 and captures["refused"] == 7

    header, frames = hex_log(out)
    assert "bus plc (modbus_tcp, framing mbap)" in header[0]
    assert "dropped         0" in header[2] and "ended: seconds" in header[2]
    sent = {f[3][:2]: f for f in frames if f[1] == "tx"}
    received = {f[3][:2]: f for f in frames if f[1] == "rx"}
    assert len(sent) >= 10, f"50 ms polls for 1 s: {len(sent)} requests"
    paired = set(sent) & set(received)
    assert len(paired) >= len(sent) - 1  # the last request's reply may come after the end
    for tid in paired:
        request, reply = sent[tid][3], received[tid][3]
        assert request[7:] == bytes([3, 0, 10, 0, 1])  # FC3, holding 10, one register
        assert reply[6:] == bytes([1, 3, 2]) + (1234).to_bytes(2, "big")
        assert sent[tid][0] <= received[tid][0]


async def test_rtu_capture_has_crc_verdicts_and_the_corrupt_reply(tmp_path: Path) -> None:
    """On a pty line, one reply with a bit flipped by the simulator is logged crc-bad, the others crc-ok."""
    link = tmp_path / "ttyRTU"
    bus = ModbusRtuBus("line", str(link), baudrate=19200, parity=Parity.EVEN)
    async with RtuSlave(bus, units=(3,)) as slave, Rig(tmp_path, RTU_MAP, link=link) as rig:
        await until(lambda: rig.segment("io", "io")["quality"] == "GOOD", 10.0, "a GOOD sample")
        out = tmp_path / "line.hex"
        task = asyncio.create_task(capture(rig.socket, "line", 1.5, out, io.StringIO(), io.StringIO()))

        async def running() -> bool:
            return "line" in (await rig.status())["captures"]["running"]

        await until(running, 5.0, "the capture running")
        slave.corrupt_next(1)
        await until(lambda: slave.corrupted == 1, 5.0, "a corrupt reply sent")
        assert await task == 0

    header, frames = hex_log(out)
    assert "framing rtu" in header[0]
    checks = [(direction, check) for _, direction, check, _ in frames]
    assert ("rx", "crc-bad") in checks
    assert checks.count(("rx", "crc-ok")) >= 5 and all(c == "crc-ok" for d, c in checks if d == "tx")
    request = next(data for _, direction, _, data in frames if direction == "tx")
    assert request[:2] == bytes([3, 3])  # unit 3, FC3


async def test_can_capture_replays_into_the_charger_simulator(tmp_path: Path) -> None:
    """The daemon's ChargerControl frames, captured as .asc and .log by python-can's writers and read back by
    can.LogReader, set the charger simulator's own decoder to what the command segment asked; the charger's
    status frames are in the log as received frames."""
    link = tmp_path / "ttyCAN"
    (tmp_path / "can").mkdir()
    shutil.copy(DBC, tmp_path / "can" / "charger.dbc")
    async with spawn_charger(link), Rig(tmp_path, CAN_MAP, link=link) as rig:
        await until(lambda: rig.segment("charger", "charger_state")["quality"] == "GOOD", 15.0, "a GOOD status")
        cmd = rig.config.device("charger").segments[1]
        client.write(cmd.name, layout_of(cmd), {"Enable": True, "Mode": 2, "VoltageLimit": 400.0,
                                                "CurrentLimit": 12.5})
        await until(lambda: client.read_meta(cmd.name).result.name == "APPLIED", 10.0, "the command applied")
        logs = [tmp_path / "can1.asc", tmp_path / "can1.log"]
        for path in logs:
            assert await capture(rig.socket, "can1", 0.6, path, io.StringIO(), io.StringIO()) == 0
        rc, _, err = await run_ctl("capture", "can1", "--seconds", "0.2", "-o", str(tmp_path / "can1.txt"),
                                   "--socket", rig.socket)
        assert rc == 64 and "name the output .asc" in err

    codecs = load_codecs(str(DBC))
    for path in logs:
        messages = list(can.LogReader(path))
        sent = [m for m in messages if not m.is_rx]
        got = [m for m in messages if m.is_rx]
        assert len(sent) >= 3, f"{path.name}: ChargerControl every 100 ms, {len(sent)} frames"
        charger = Charger(codecs)
        for msg in sent:
            charger.receive(msg)
        assert (charger.enabled, charger.voltage_limit, charger.current_limit) == (True, 400.0, 12.5), path.name
        assert charger.controls == len(sent)
        status = codecs["ChargerStatus"]
        assert got and all(m.arbitration_id == status.frame_id for m in got)
        assert status.decode(got[-1].data)["ChargerStatus.AcVoltage"] == pytest.approx(230.0)


async def test_gatewayctl_capture_errors_like_the_other_commands(tmp_path: Path, plc: SimServer) -> None:
    """An unknown bus: exit 64 naming the buses; no daemon: exit 69 with status's message; no file either way."""
    async with Rig(tmp_path, TCP_MAP, port=plc.port) as rig:
        out = tmp_path / "x.txt"
        rc, _, err = await run_ctl("capture", "belt", "--seconds", "1", "-o", str(out), "--socket", rig.socket)
        assert rc == 64 and "no bus 'belt'" in err and "(buses: plc)" in err
        rc, _, err = await run_ctl("capture", "plc", "--seconds", "7200", "-o", str(out), "--socket", rig.socket)
        assert rc == 2 and "seconds must be in (0, 3600]" in err
        assert not out.exists()

        # Ctrl-C (SIGINT to the real command) ends the capture early with a complete file.
        early = tmp_path / "early.txt"
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "gatewayd.ctl.main", "capture", "plc", "--seconds", "60", "-o", str(early),
            "--socket", rig.socket, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=REPO)

        async def running() -> bool:
            return "plc" in (await rig.status())["captures"]["running"]

        await until(running, 10.0, "the capture running")
        proc.send_signal(signal.SIGINT)
        output, _ = await asyncio.wait_for(proc.communicate(), 10.0)
        assert proc.returncode == 0, output
        assert b"ended: the client asked to stop" in output
        header, _ = hex_log(early)
        assert "ended: the client asked to stop" in header[2]

        # A reload that replaces the bus ends its capture (exit 1, the file complete up to then).
        task = asyncio.create_task(capture(rig.socket, "plc", 60.0, early, io.StringIO(), io.StringIO()))
        await until(running, 10.0, "the capture running")
        rig.write_map(TCP_MAP.replace("timeout: 300ms", "timeout: 400ms"), port=plc.port)
        rig.signal(signal.SIGHUP)
        assert await asyncio.wait_for(task, 10.0) == 1
        assert "ended: the bus was replaced by a reload" in hex_log(early)[0][2]
    rc, _, err = await run_ctl("capture", "plc", "--seconds", "1", "-o", str(out), "--socket", rig.socket)
    _, _, status_err = await run_ctl("status", "--socket", rig.socket)
    assert rc == 69 and "is gatewayd running?" in err
    assert err.split(":", 2)[2] == status_err.split(":", 2)[2]  # the same words after the socket's path
    assert not out.exists()


async def test_a_client_that_does_not_keep_up_costs_dropped_frames_not_the_bus(tmp_path: Path) -> None:
    """The tap never waits: beyond QUEUE_LIMIT frames between two flushes it drops and counts; the end line
    says so, and the tap is removed when the stream ends."""
    path = tmp_path / "map.yaml"
    path.write_text(TCP_MAP.format(port=1, sfx="q"))
    config = load(path)
    bus = config.bus("plc")
    assert isinstance(bus, ModbusTcpBus)
    driver = MbapDriver(bus)
    link = BusLink(bus, RegisterBus(bus, driver))
    captures = Captures(lambda: {"plc": link}, lambda: config)
    started = captures.start({"cmd": "capture", "bus": "plc", "seconds": 0.05})
    assert not isinstance(started, dict)
    point = tap_point(link)
    assert point is driver and driver.tap is not None
    tap: Callable[[bool, bytes], None] = driver.tap
    for i in range(QUEUE_LIMIT + 100):
        tap(i % 2 == 0, b"\x00\x01")
    lines: list[dict[str, Any]] = []
    async with contextlib.aclosing(started.lines()) as stream:
        async for line in stream:
            lines.append(json.loads(line))
    assert lines[0]["capture"]["framing"] == "mbap"
    assert sum(len(line.get("f", ())) for line in lines) == QUEUE_LIMIT
    assert lines[-1]["end"] == "seconds" and lines[-1]["dropped"] == 100 and lines[-1]["frames"] == QUEUE_LIMIT
    assert driver.tap is None and captures.running == {}

    # Bounded in bytes too (a serial read may hold 8 KiB): 1 MiB queued at most, lines kept short for the client.
    started = captures.start({"cmd": "capture", "bus": "plc", "seconds": 0.05})
    assert not isinstance(started, dict) and driver.tap is not None
    for _ in range(300):
        driver.tap(False, bytes(8192))
    async with contextlib.aclosing(started.lines()) as stream:
        raw = [line async for line in stream]
    end = json.loads(raw[-1])
    assert end["frames"] == QUEUE_BYTES // 8192 and end["dropped"] == 300 - QUEUE_BYTES // 8192
    assert max(len(line) for line in raw) < 2 * LINE_BYTES


def test_hex_framing_cuts_the_mbap_stream_and_checks_uart_frames() -> None:
    """gatewayctl's framing of received bytes (pure codecs): MBAP frames cut from any split of the TCP stream;
    JBD replies checked by the protocol's own deframer, a flipped checksum byte sum-bad, a cut frame short."""
    mbap = MbapFramer(stream=True)
    one, two = encode_adu(7, 1, bytes([3, 2, 0, 42])), encode_adu(8, 1, bytes([3, 2, 0, 43]))
    stream = one + two
    frames = mbap.feed(1.0, "rx", stream[:3]) + mbap.feed(1.1, "rx", stream[3:12]) + mbap.feed(1.2, "rx", stream[12:])
    assert [(f.stamp, f.data) for f in frames] == [(1.0, one), (1.1, two)] and mbap.finish() == []

    uart = LineFramer(CHECKS["jbd"], char_time=1 / 960, silence=0.0)
    request, reply = jbd.encode_request(0x03), jbd.encode_response(0x03, bytes(range(23)))
    bad = reply[:-2] + bytes([reply[-2] ^ 1, reply[-1]])
    lines: list[Frame] = []
    for t, (direction, data) in enumerate([("tx", request), ("rx", reply[:10]), ("rx", reply[10:]), ("tx", request),
                                           ("rx", bad), ("tx", request), ("rx", reply[:-4])]):
        lines += uart.feed(t * 0.001, direction, data)  # pieces 1 ms apart: one frame, no silence between
    lines += uart.finish()
    assert [(f.direction, f.check) for f in lines] == [("tx", "sum-ok"), ("rx", "sum-ok"), ("tx", "sum-ok"),
                                                       ("rx", "sum-bad"), ("tx", "sum-ok"), ("rx", "short")]
    assert lines[1].data == reply and lines[1].line().split(" ", 3)[3] == reply.hex(" ")


async def test_uart_capture_of_a_daly_bms_checks_every_frame(tmp_path: Path) -> None:
    """A UART line (the serial edge under a BMS driver): the Daly simulator's replies, several frames per request,
    each on its line with the protocol's checksum verdict; the requests too."""
    link = tmp_path / "ttyBMS"
    async with BmsSim("daly", link, _battery()), Rig(tmp_path, BMS_MAP, link=link, protocol="daly") as rig:
        await until(lambda: rig.segment("bms", "bms")["quality"] == "GOOD", 10.0, "a GOOD sample")
        out = tmp_path / "uart.txt"
        assert await capture(rig.socket, "uart", 1.0, out, io.StringIO(), io.StringIO()) == 0
    header, frames = hex_log(out)
    assert "(serial, framing daly)" in header[0]
    sent = [f for f in frames if f[1] == "tx"]
    got = [f for f in frames if f[1] == "rx"]
    assert len(sent) >= 5 and len(got) > len(sent)  # a cell-voltage request is answered by several frames
    assert {f[2] for f in frames} == {"sum-ok"} and all(len(f[3]) == 13 and f[3][0] == 0xA5 for f in frames)


def test_every_bus_of_the_demo_map_has_a_tap_point_and_a_framing() -> None:
    """Each kind of bus the demo runs (Modbus TCP, RTU, CANopen over slcan, a JBD UART) offers its tap where
    runtime/capture.py looks for it (no IO: drivers open nothing before `open()`)."""
    config = load(REPO / "etc" / "gatewayd.yaml")
    found = {}
    for bus in config.buses:
        sample = RegisterBus(bus, drivers.create(bus)) if protocols.registers(bus.kind) else \
            drivers.create_sample_bus(bus)
        point = tap_point(BusLink(bus, sample))
        assert point is not None and point.tap is None, bus.name
        found[bus.name] = (type(point).__name__, framing(config, bus.name))
    assert found == {"plc": ("MbapDriver", "mbap"), "arm": ("MbapDriver", "mbap"),
                     "rs485": ("ModbusRtuDriver", "rtu"), "can0": ("CanLink", "can"),
                     "bms_uart": ("SerialEdge", "jbd")}
