"""The conveyor PLC simulator: belt with a speed ramp, part sensors, temperature and the packing handshake.

Register map (zero-based protocol addresses; docs/devices/conveyor.md is the reference):

    coil 0          part_present     a part waits at the packing station (cleared by the handshake)
    coil 1          infeed_sensor    light barrier at the infeed: a part is passing it
    coil 2          belt_running     the belt moves (actual speed above 0.01 m/s)
    coil 5          packing_done     ROS pulses it 0 -> 1 when the part was picked: the PLC clears
                                     part_present and counts the part (the PLC never writes this coil)
    discrete 0      estop_ok         emergency-stop circuit closed (always 1 here)
    discrete 1      guard_closed     safety guard closed (always 1 here)
    input 0         heartbeat        uint16, +1 every PLC cycle
    input 1         state            uint16: 0 stopped, 1 running, 2 part waiting at the station
    input 4..5      parts_count      uint32, parts packed since power-up
    holding 10..11  belt_speed       float32 m/s, actual; follows the setpoint with the ramp
    holding 20      temperature      int16, degC = raw * 0.1 - 40 (motor temperature)
    holding 30..37  label            string, 8 registers = 16 characters
    holding 40..41  speed_setpoint   float32 m/s, written by ROS; the PLC limits it to 0..2.5
    holding 42..43  ramp             float32 m/s^2, acceleration limit (default 0.5)
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from dataclasses import dataclass, field

from gatewayd.codecs.modbus import round_half_away
from gatewayd.model import Encoding, Register, Table
from tools.sim.server import SimServer

PART_PRESENT = Register(Table.COIL, 0, Encoding.BIT)
INFEED_SENSOR = Register(Table.COIL, 1, Encoding.BIT)
BELT_RUNNING = Register(Table.COIL, 2, Encoding.BIT)
PACKING_DONE = Register(Table.COIL, 5, Encoding.BIT)
ESTOP_OK = Register(Table.DISCRETE, 0, Encoding.BIT)
GUARD_CLOSED = Register(Table.DISCRETE, 1, Encoding.BIT)
HEARTBEAT = Register(Table.INPUT, 0, Encoding.UINT16)
STATE = Register(Table.INPUT, 1, Encoding.UINT16)
PARTS_COUNT = Register(Table.INPUT, 4, Encoding.UINT32)
BELT_SPEED = Register(Table.HOLDING, 10, Encoding.FLOAT32)
TEMPERATURE = Register(Table.HOLDING, 20, Encoding.INT16)
LABEL = Register(Table.HOLDING, 30, Encoding.STRING, count=8)
SPEED_SETPOINT = Register(Table.HOLDING, 40, Encoding.FLOAT32)
RAMP = Register(Table.HOLDING, 42, Encoding.FLOAT32)

STOPPED, RUNNING, PART_WAITING = 0, 1, 2


@dataclass
class ConveyorModel:
    """The belt's physics and the PLC's logic, advanced in fixed steps; the same seed gives the same run.

    Parts are put on the belt at the infeed after a random stretch of belt travel (0.4..1.2 m), ride to
    the packing station `length` metres on, and queue there `spacing` apart until packed.
    """

    seed: int = 0
    length: float = 2.0
    spacing: float = 0.3
    max_speed: float = 2.5
    ramp: float = 0.5
    ambient: float = 25.0
    setpoint: float = 0.0
    speed: float = 0.0
    temperature: float = 25.0
    parts_count: int = 0
    heartbeat: int = 0
    parts: list[float] = field(default_factory=list)  # positions along the belt, front (largest) first
    rng: random.Random = field(init=False)
    _next_part: float = field(init=False)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self._next_part = self.rng.uniform(0.4, 1.2)

    @property
    def part_present(self) -> bool:
        return bool(self.parts) and self.parts[0] >= self.length

    @property
    def infeed_sensor(self) -> bool:
        return bool(self.parts) and self.parts[-1] < 0.05

    @property
    def belt_running(self) -> bool:
        return self.speed > 0.01

    @property
    def state(self) -> int:
        if self.part_present:
            return PART_WAITING
        return RUNNING if self.belt_running else STOPPED

    def step(self, dt: float) -> None:
        """Advance the belt, the parts on it and the motor temperature by `dt` seconds."""
        target = min(max(self.setpoint, 0.0), self.max_speed)
        change = max(-self.ramp * dt, min(self.ramp * dt, target - self.speed))
        self.speed = max(0.0, self.speed + change)
        travel = self.speed * dt
        limit = self.length
        for i, position in enumerate(self.parts):
            self.parts[i] = limit = min(position + travel, limit)
            limit -= self.spacing
        self._next_part -= travel
        if self._next_part <= 0 and (not self.parts or self.parts[-1] >= self.spacing):
            self.parts.append(0.0)
            self._next_part = self.rng.uniform(0.4, 1.2)
        warm = self.ambient + 12.0 * self.speed / self.max_speed
        self.temperature += (warm - self.temperature) * min(1.0, dt / 20.0) + self.rng.gauss(0.0, 0.02)
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF

    def packing_done(self) -> bool:
        """The arm took the part at the station: count it and free the station (False if none was there)."""
        if not self.part_present:
            return False
        self.parts.pop(0)
        self.parts_count = (self.parts_count + 1) & 0xFFFFFFFF
        return True


class ConveyorSim(SimServer):
    """The conveyor PLC as a Modbus TCP server; `tick` seconds per PLC cycle (None: only `advance()` steps)."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        unit: int = 1,
        seed: int = 0,
        tick: float | None = 0.05,
        label: str = "CONVEYOR-01",
    ) -> None:
        super().__init__(host=host, port=port, units=(unit,), size=64)
        self.model = ConveyorModel(seed=seed)
        self.tick = tick
        self.label = label
        self._ticker: asyncio.Task[None] | None = None
        self._done_seen = False
        self._booted = False

    async def start(self) -> None:
        await super().start()
        if not self._booted:  # first power-up: constant data; later restarts keep the tables
            self._booted = True
            await self.set(LABEL, self.label)
            await self.set(RAMP, self.model.ramp)
            await self.set(ESTOP_OK, True)
            await self.set(GUARD_CLOSED, True)
        await self.publish()
        if self.tick is not None:
            self._ticker = asyncio.create_task(self._run(self.tick), name=f"conveyor tick :{self.port}")

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None
        await super().stop()

    async def advance(self, dt: float) -> None:
        """One PLC cycle of `dt` seconds: read the commands, step the model, publish the state."""
        self.model.setpoint = float(await self.get(SPEED_SETPOINT))
        ramp = float(await self.get(RAMP))
        self.model.ramp = ramp if ramp > 0 else self.model.ramp
        self.model.step(dt)
        await self.publish()

    async def publish(self) -> None:
        """Write the model's state into the tables."""
        m = self.model
        await self.set_words(Table.COIL, 0, (int(m.part_present), int(m.infeed_sensor), int(m.belt_running)))
        await self.set(HEARTBEAT, m.heartbeat)
        await self.set(STATE, m.state)
        await self.set(PARTS_COUNT, m.parts_count)
        await self.set(BELT_SPEED, m.speed)
        raw = round_half_away((m.temperature + 40.0) / 0.1)
        await self.set(TEMPERATURE, max(-32768, min(32767, raw)))

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        # The handshake reacts to the rising edge of packing_done as written by the client.
        if table is not Table.COIL or not address <= PACKING_DONE.address < address + len(values):
            return
        done = bool(values[PACKING_DONE.address - address])
        if done and not self._done_seen and self.model.packing_done():
            await self.publish()
        self._done_seen = done

    async def _run(self, tick: float) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            due += tick
            await asyncio.sleep(max(0.0, due - loop.time()))
            await self.advance(tick)
