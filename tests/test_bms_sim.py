"""The BMS simulator as the demo runs it: `python -m tools.sim.bms`, its battery model and its signals."""

from __future__ import annotations

import asyncio
import signal
import sys
from pathlib import Path

import pytest

from gatewayd.config import loads
from gatewayd.drivers.bms import serial_line
from gatewayd.model import SerialBus
from tests.rig import REPO
from tests.test_serial_driver import Recorder
from tools.sim.bms import Battery

pytestmark = pytest.mark.timeout(30)


def test_battery_discharges_charges_and_protects() -> None:
    """Load lowers the charge, the charger raises it; a short circuit opens the discharge FET and stops the load."""
    battery = Battery(cells=4, temperatures=2, capacity=10.0, soc=0.5, load=10.0, charger=20.0)
    battery.step(360.0)  # 10 A for 6 min from a 10 Ah pack: -10 %
    assert battery.soc == pytest.approx(0.4)
    battery.charging = True
    battery.step(360.0)
    assert battery.soc == pytest.approx(0.5)
    volts = battery.cell_voltages()
    assert len(set(volts)) == 4 and max(volts) - min(volts) < 0.04  # imbalanced, a little
    battery.protections.add("short_circuit")
    assert not battery.discharge_fet and battery.current == pytest.approx(20.0)
    assert battery.basic_info().protection == 1 << 10


async def _line(proc: asyncio.subprocess.Process) -> str:
    assert proc.stdout is not None
    return (await asyncio.wait_for(proc.stdout.readline(), 20)).decode().rstrip("\n")


async def test_cli_prints_ready_answers_and_toggles_the_event_on_sigusr1(tmp_path: Path) -> None:
    """`--protocol daly --link PATH`: `bms PATH`, `ready`; a driver reads it; SIGUSR1 raises the protection."""
    link = tmp_path / "ttyBMS"
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "tools.sim.bms", "--protocol", "daly", "--link", str(link), "--cells", "4",
        "--temperatures", "2", "--event", "charge_overcurrent", cwd=REPO, stdout=asyncio.subprocess.PIPE)
    try:
        assert await _line(proc) == f"bms {link}"
        assert await _line(proc) == "ready"
        config = loads(f'buses:\n  u: {{kind: serial, device: "{link}"}}\ndevices:\n  bms:\n    bus: u\n'
                       f"    protocol: daly\n    cells: 4\n    temperatures: 2\n    state_file: e.json\n",
                       str(tmp_path / "map.yaml"))
        bus = config.buses[0]
        assert isinstance(bus, SerialBus)
        line = serial_line(bus)
        await line.open()
        driver = line.attach(config.devices[0])
        sink = Recorder()
        await driver.start(sink)
        await driver.cycle()
        assert sink.samples[-1]["protection"] == 0 and len(sink.samples[-1]["cell_voltage"]) == 4  # type: ignore[arg-type]
        proc.send_signal(signal.SIGUSR1)
        for _ in range(50):  # bounded: the signal is handled within a few polls
            await driver.cycle()
            if sink.samples[-1]["protection"] == 1 << 8:
                break
            await asyncio.sleep(0.02)
        await driver.cycle()  # the signal may have come between this poll's MOS and failure replies
        assert sink.samples[-1]["protection"] == 1 << 8 and sink.samples[-1]["charge_fet"] is False
        await driver.close()
        await line.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(proc.wait(), 10) == 0
    assert not link.exists()
