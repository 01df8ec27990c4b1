"""A shared serial line through the daemon: a slow device's long reads must not starve a fast one (EDF turns)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gatewayd.model import ModbusRtuBus, Parity
from tests.rig import Rig, until
from tools.sim.rtu import RtuSlave

pytestmark = pytest.mark.timeout(40)

MAP = """
buses:
  line: {{kind: modbus_rtu, device: "{link}", baudrate: 19200, parity: E, stopbits: 1, timeout: 400ms}}
devices:
  fast:
    bus: line
    unit_id: 3
    poll: 100ms
    segments:
      f_{sfx}: {{direction: to_ros, fields: {{v: {{type: UINT, from: {{holding: 0}}}}}}}}
  meter:
    bus: line
    unit_id: 5
    poll: 1s
    max_gap: 0
    segments:
      m_{sfx}:
        direction: to_ros
        fields:
          a: {{type: "ARRAY[0..124] OF UINT", from: {{holding: 0}}}}
          b: {{type: "ARRAY[0..124] OF UINT", from: {{holding: 200}}}}
          c: {{type: "ARRAY[0..124] OF UINT", from: {{holding: 400}}}}
          d: {{type: "ARRAY[0..124] OF UINT", from: {{holding: 600}}}}
"""


async def test_slow_device_long_reads_do_not_starve_the_fast_one(tmp_path: Path) -> None:
    """At 19200 8E1 a 125-register reply takes ~146 ms; the meter reads four per second. Turns are granted per
    transaction by deadline, so the 100 ms device waits at most one such reply: it misses at most about one
    slot per meter cycle (a grant per whole cycle would cost it ~5 slots each time)."""
    link = tmp_path / "ttyRTU"
    bus = ModbusRtuBus("line", str(link), baudrate=19200, parity=Parity.EVEN)
    async with RtuSlave(bus, units=(3, 5), size=1024, paced=True), Rig(tmp_path, MAP, link=link) as rig:
        await until(lambda: rig.dump("meter")["segments"][rig.name("m")]["quality"] == "GOOD", 10.0, "meter read")
        start = await rig.status()

        async def three_meter_cycles() -> bool:
            return bool((await rig.status())["devices"]["meter"]["polls"] >= start["devices"]["meter"]["polls"] + 3)

        await until(three_meter_cycles, 10.0, "three meter cycles")
        end = await rig.status()
        meter_cycles = end["devices"]["meter"]["polls"] - start["devices"]["meter"]["polls"]
        overruns = end["devices"]["fast"]["overruns"] - start["devices"]["fast"]["overruns"]
        # About one per meter cycle by design; 3 leaves room for a loaded machine's scheduling (it failed at 7
        # for 3 cycles while other suites ran) and still fails clearly for grants per whole cycle (~5 per cycle).
        assert overruns <= 3 * meter_cycles, (overruns, meter_cycles)
        assert end["devices"]["fast"]["state"] == "GOOD" and end["devices"]["fast"]["timeouts"] == 0
