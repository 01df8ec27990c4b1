"""Serial BMSs end to end: the simulator on a pty, the real daemon, the segment read by the gcc-built ROBIN reader."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest

from gatewayd.codecs.checksums import CHECKSUMS
from gatewayd.codecs.frames import BinaryFormat, encode_binary
from gatewayd.codegen.header import render_header
from gatewayd.ctl.dump import print_status, render_bms
from gatewayd.ctl.main import main
from gatewayd.protocols.bms import bms_segment
from gatewayd.shm.dumpshape import jsonable
from gatewayd.shm.layout import layout_of
from gatewayd.snapshot import bms_summary
from tests import cpeer
from tests.rig import Rig, until
from tools.sim.bms import Battery, BmsSim
from tools.sim.rtu import PtyPort

pytestmark = [
    pytest.mark.timeout(60),
    pytest.mark.skipif(not cpeer.gcc_available(), reason="gcc is needed for the ROBIN reader"),
]

BMS_MAP = """
buses:
  uart: {{kind: serial, device: "{link}", baudrate: 9600, timeout: 300ms, backoff: {{min: 100ms, max: 300ms}}}}
devices:
  bms:
    bus: uart
    protocol: {protocol}
    poll: 100ms
    cells: 4
    temperatures: 2
    segment: bms_{sfx}
    overcurrent: 8
    design_capacity: 50
    technology: life
    location: rear bay
    state_file: energy.json
"""

FRAMES_MAP = """
buses:
  aux_uart: {{kind: serial, device: "{link}", baudrate: 115200, timeout: 300ms}}
devices:
  aux_bms:
    bus: aux_uart
    protocol: frames
    poll: 100ms
    frame: {{start: "#", end: "\\r\\n", separator: ",", checksum: xor8}}
    segments:
      aux_{sfx}:
        direction: to_ros
        fields:
          voltage: {{type: REAL, from: {{index: 0}}, scale: 0.01, unit: V}}
          current: {{type: REAL, from: {{index: 1}}, scale: 0.01, unit: A}}
          soc:     {{type: USINT, from: {{regex: "SOC=(\\\\d+)"}}, unit: "%"}}
"""


def _battery() -> Battery:
    return Battery(cells=4, temperatures=2, capacity=50.0, soc=0.6, load=10.0, seed=3)


async def _reader(rig: Rig, tmp_path: Path, device: str) -> Path:
    header = tmp_path / "structs.h"
    header.write_text(render_header(rig.config))
    segment = rig.config.device(device).segments[0]
    return await asyncio.to_thread(cpeer.build_peer, tmp_path, header, layout_of(segment))


def _fields(rig: Rig, device: str) -> dict[str, Any]:
    seg = rig.dump(device)["segments"][rig.config.device(device).segments[0].name]
    return {name: f["value"] for name, f in seg["fields"].items()} if seg["quality"] == "GOOD" else {}


def _quality(rig: Rig, device: str) -> str | None:
    seg: dict[str, Any] = rig.dump(device)["segments"][rig.config.device(device).segments[0].name]
    return seg["quality"]


@pytest.mark.parametrize("protocol", ["jbd", "daly"])
async def test_bms_values_reach_the_robin_reader(tmp_path: Path, protocol: str) -> None:
    """Each BMS protocol through the daemon: the C reader sees the battery the simulator models."""
    link = tmp_path / "ttyBMS"
    async with BmsSim(protocol, link, _battery()) as sim, Rig(tmp_path, BMS_MAP, link=link,
                                                             protocol=protocol) as rig:
        reader = await _reader(rig, tmp_path, "bms")
        await until(lambda: _fields(rig, "bms").get("present") is True, 10.0, "a GOOD sample")
        fields, _ = await asyncio.to_thread(cpeer.read_once, reader, rig.name("bms"), keep=True)
        cells = sim.battery.cell_voltages()
        assert float(fields["voltage"]) == pytest.approx(sum(cells), abs=0.1)
        assert float(fields["current"]) == pytest.approx(-10.0, abs=0.1)
        assert float(fields["percentage"]) == pytest.approx(0.6, abs=0.011)
        assert float(fields["cell_voltage[2]"]) == pytest.approx(cells[2], abs=0.002)
        assert float(fields["cell_delta"]) == pytest.approx(max(cells) - min(cells), abs=0.003)
        assert fields["cell_min_index"] == str(cells.index(min(cells)))
        assert fields["power_supply_status"] == "2"  # DISCHARGING
        assert fields["power_supply_health"] == "1"  # GOOD
        assert fields["power_supply_technology"] == "4"  # LIFE
        assert fields["location"] == "rear bay"
        assert fields["overcurrent"] == "1" and float(fields["overcurrent_limit"]) == 8.0
        assert float(fields["design_capacity"]) == 50.0
        sim.protect("short_circuit")
        # Daly reports FETs (0x93) and faults (0x98) in separate exchanges of one poll: a protection that trips
        # between them shows in that poll's faults and in the next poll's FETs, so wait for both.
        await until(lambda: _fields(rig, "bms").get("protection") == 1 << 10
                    and _fields(rig, "bms").get("discharge_fet") is False, 5.0, "short circuit reported, FET off")
        values = _fields(rig, "bms")
        assert values["discharge_fet"] is False and values["power_supply_health"] == 5
        assert any(e.get("event") == "bms protection" and e.get("active") == ["short_circuit"]
                   for e in rig.events())


async def test_frames_device_reaches_the_robin_reader(tmp_path: Path) -> None:
    """The issue's frames device: a record printed on its own, fields by index and regex, scaled."""
    link = tmp_path / "ttyAUX"
    async with BmsSim("frames", link, _battery(), period=0.05) as sim, Rig(tmp_path, FRAMES_MAP, link=link) as rig:
        reader = await _reader(rig, tmp_path, "aux_bms")
        await until(lambda: _fields(rig, "aux_bms").get("soc") == 60, 10.0, "a GOOD record")
        fields, _ = await asyncio.to_thread(cpeer.read_once, reader, rig.name("aux"), keep=True)
        assert float(fields["voltage"]) == pytest.approx(sum(sim.battery.cell_voltages()), abs=0.011)
        assert float(fields["current"]) == pytest.approx(-10.0)
        assert fields["soc"] == "60"


async def test_junk_corruption_and_truncation_never_publish_a_half_frame(tmp_path: Path) -> None:
    """Garbage between frames, corrupt and truncated replies: misses at worst, every published sample whole."""
    link = tmp_path / "ttyBMS"
    async with BmsSim("jbd", link, _battery()) as sim, Rig(tmp_path, BMS_MAP, link=link, protocol="jbd") as rig:
        await until(lambda: _quality(rig, "bms") == "GOOD", 10.0, "first sample")
        sim.junk = b"\xdd\x03\x00\xff\x77garbage\x00\xdd"
        sim.corrupt_next(3)
        sim.truncate_next(3)
        seen: list[dict[str, Any]] = []
        for _ in range(40):  # bounded: about 2 s of samples
            values = _fields(rig, "bms")
            if values:
                seen.append(values)
            await asyncio.sleep(0.05)
        assert seen, "no GOOD sample while the line was noisy"
        for values in seen:
            assert all(math.isfinite(v) for v in values["cell_voltage"])
            assert values["voltage"] == pytest.approx(sum(values["cell_voltage"]), abs=0.05)
        status = (await rig.status())["devices"]["bms"]
        assert status["driver"]["bad_frames"] > 0 and status["driver"]["junk_bytes"] > 0
        assert _quality(rig, "bms") in ("GOOD", "STALE")


async def test_port_disappearing_is_comm_lost_and_it_comes_back(tmp_path: Path) -> None:
    """Unplugging the adapter (the pty closed, its path gone): COMM_LOST at once, GOOD again once it returns."""
    link = tmp_path / "ttyBMS"
    async with BmsSim("daly", link, _battery()) as sim, Rig(tmp_path, BMS_MAP, link=link, protocol="daly") as rig:
        await until(lambda: _quality(rig, "bms") == "GOOD", 10.0, "first sample")
        sim.unplug()
        await until(lambda: _quality(rig, "bms") == "COMM_LOST", 5.0, "COMM_LOST")
        await asyncio.sleep(0.5)  # a few reopen attempts against the missing path
        sim.plug()
        await until(lambda: _quality(rig, "bms") == "GOOD", 10.0, "GOOD after the port returned")
        status = await rig.status()
        assert status["buses"]["uart"]["reconnects"] >= 1


async def test_energy_counter_survives_a_daemon_restart(tmp_path: Path) -> None:
    """The Wh used are saved on stop and carried on after a restart: the first sample after it starts from there."""
    link = tmp_path / "ttyBMS"
    async with BmsSim("jbd", link, _battery()):
        rig = Rig(tmp_path, BMS_MAP, link=link, protocol="jbd")
        async with rig:  # 10 A at about 13 V: some 13 mWh per 100 ms poll
            await until(lambda: _fields(rig, "bms").get("energy_total", 0) > 0.03, 10.0, "energy counted")
        first = json.loads((tmp_path / "energy.json").read_text())
        assert first["version"] == 1 and first["total_wh"] > 0.03 and first["today_wh"] == first["total_wh"]
        async with rig:
            await until(lambda: _quality(rig, "bms") == "GOOD", 10.0, "first sample after the restart")
            values = _fields(rig, "bms")
            assert values["energy_total"] >= first["total_wh"]
            assert values["energy_today"] >= first["today_wh"]


async def test_corrupt_energy_state_is_reported_and_started_afresh(tmp_path: Path) -> None:
    """A torn or foreign state file does not stop the daemon: logged, and counting starts from 0."""
    (tmp_path / "energy.json").write_text('{"version": 1, "day": "2026-01-0')
    link = tmp_path / "ttyBMS"
    async with BmsSim("jbd", link, _battery()), Rig(tmp_path, BMS_MAP, link=link, protocol="jbd") as rig:
        await until(lambda: _quality(rig, "bms") == "GOOD", 10.0, "first sample")
        assert any(e.get("event") == "energy state starts afresh" and "unusable" in e.get("reason", "")
                   for e in rig.events())


async def test_dump_bms_is_a_battery_table_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`gatewayctl dump bms`: units, protections by name, the lowest and highest cell marked; --json the same."""
    link = tmp_path / "ttyBMS"
    async with BmsSim("jbd", link, _battery()) as sim, Rig(tmp_path, BMS_MAP, link=link, protocol="jbd") as rig:
        sim.protect("cell_overvoltage")
        await until(lambda: _fields(rig, "bms").get("protection") == 1, 10.0, "a sample with the protection")
        cells = sim.battery.cell_voltages()
        assert main(["--config", str(rig.map_path), "dump", "bms"]) == 0
        text = capsys.readouterr().out
        lowest, highest = cells.index(min(cells)) + 1, cells.index(max(cells)) + 1
        assert f"cell  {lowest}   {min(cells):.3f} V  <- min" in text
        assert f"cell  {highest}   {max(cells):.3f} V  <- max" in text
        assert "protection    cell_overvoltage" in text and "health OVERVOLTAGE, LIFE" in text
        assert "over-current  ALARM: |-10.0 A| above 8.0 A" in text and " Wh today" in text
        assert main(["--config", str(rig.map_path), "dump", "bms", "--json"]) == 0
        state = json.loads(capsys.readouterr().out)
        fields = state["segments"][rig.name("bms")]["fields"]
        sensors = fields["sensor_temperature"]["value"]
        assert len(sensors) == 2 and fields["temperature"]["value"] == max(sensors)
        assert f"sensors {sensors[0]:.1f}, {sensors[1]:.1f} degC" in text
        assert fields["cell_temperature"]["value"] == ["NaN"] * 4  # one per cell, none measured
        assert not [line for line in text.splitlines() if "cell " in line and "degC" in line]  # so not shown
        bms = state["segments"][rig.name("bms")]["bms"]
        assert bms["protection"] == ["cell_overvoltage"] and bms["health"] == "OVERVOLTAGE"
        assert [c["mark"] for c in bms["cells"]].count("min") == 1
        assert bms["cells"][lowest - 1]["mark"] == "min" and bms["cells"][highest - 1]["mark"] == "max"
        assert state["segments"][rig.name("bms")]["fields"]["cell_voltage"]["unit"] == "V"
        print_status(await rig.status())
        status = capsys.readouterr().out
        assert "bus uart (serial): up" in status and "traffic: up True, rx bytes" in status
        assert "driver: requests" in status and "protection cell_overvoltage" in status


def test_dump_bms_shows_cell_temperatures_only_when_one_is_known() -> None:
    """A cell line gets its temperature once any cell's is finite; all NaN (JBD, Daly) shows none."""
    segment = bms_segment("bms_state", 2, 1)
    values = {**layout_of(segment).unpack(bytes(layout_of(segment).size)), "cell_voltage": (3.3, 3.31),
              "cell_temperature": (math.nan, math.nan), "sensor_temperature": (24.5,), "temperature": 24.5}
    fields = {f.name: {"value": jsonable(values[f.name]), "unit": f.unit} for f in segment.fields}
    text = "\n".join(render_bms("bms_state", {"fields": fields, "bms": bms_summary(fields)}))
    assert "sensors 24.5 degC" in text and "cell  2   3.310 V" in text
    assert not [line for line in text.splitlines() if "cell " in line and "degC" in line]
    fields["cell_temperature"]["value"] = [30.4, "NaN"]
    text = "\n".join(render_bms("bms_state", {"fields": fields, "bms": bms_summary(fields)}))
    assert "cell  1   3.300 V  30.4 degC  <- min" in text and "cell  2   3.310 V  n/a" in text


BINARY_MAP = """
buses:
  meter_uart: {{kind: serial, device: "{link}", baudrate: 115200, timeout: 300ms}}
devices:
  meter:
    bus: meter_uart
    protocol: frames
    poll: 100ms
    frame: {{format: binary, start: "AA 55", length: 10, checksum: crc16_modbus, checksum_order: little}}
    segments:
      meter_{sfx}:
        direction: to_ros
        fields:
          voltage: {{type: REAL, from: {{offset: 2, encoding: uint16}}, scale: 0.01, unit: V}}
          current: {{type: REAL, from: {{offset: 4, encoding: int16, byte_order: little}}, scale: 0.1, unit: A}}
          soc: {{type: USINT, from: {{offset: 6, encoding: uint8}}, unit: "%"}}
          charging: {{type: BOOL, from: {{offset: 7, encoding: uint8}}}}
"""


async def test_binary_records_reach_the_robin_reader(tmp_path: Path) -> None:
    """A device printing fixed-length binary records (CRC-16/MODBUS, low byte first) through the daemon."""
    link = tmp_path / "ttyMETER"
    fmt = BinaryFormat(b"\xaa\x55", 10, CHECKSUMS["crc16_modbus"], "little")
    record = encode_binary(fmt, (5270).to_bytes(2, "big") + (-123).to_bytes(2, "little", signed=True) + bytes((81, 1)))
    port = PtyPort(link)
    master = port.open()

    async def device() -> None:  # prints a record every 50 ms, as such a meter does
        while True:
            with contextlib.suppress(BlockingIOError):
                os.write(master, record)
            await asyncio.sleep(0.05)

    printer = asyncio.create_task(device())
    try:
        async with Rig(tmp_path, BINARY_MAP, link=link) as rig:
            reader = await _reader(rig, tmp_path, "meter")
            await until(lambda: _fields(rig, "meter").get("soc") == 81, 10.0, "a GOOD record")
            fields, _ = await asyncio.to_thread(cpeer.read_once, reader, rig.name("meter"), keep=True)
            assert float(fields["voltage"]) == pytest.approx(52.70)
            assert float(fields["current"]) == pytest.approx(-12.3)
            assert fields["soc"] == "81" and fields["charging"] == "1"
    finally:
        printer.cancel()
        port.close()
