"""The HC10 arm simulator: a plausible cobot Modbus map (our own, not Yaskawa's) with joint motion to targets.

Register map (zero-based protocol addresses; docs/devices/hc10.md is the reference). A real HC10 on a
YRC1000 exposes whatever its integrator mapped (MotoPlus or the controller's I/O and register mapping);
this is the simulator's own layout, used by the demo map.

    input 0..11     joints           6 x float32 rad, axes S L U R B T
    input 12..23    velocities       6 x float32 rad/s
    input 24        status           uint16 bits: 0 servo_on, 1 running, 2 alarm, 3 estop, 4 in_position,
                                     5 remote, 6 hold
    input 25        alarm_code       uint16, 0 = none (codes below)
    input 26        job              uint16, job of the last accepted start
    input 27        speed_override   uint16 %, in effect
    input 28        heartbeat        uint16, +1 every controller cycle
    holding 100     servo_on         uint16 0/1 (level): 1 switches the servos on, 0 off
    holding 101     start_job        uint16 (rising edge of nonzero starts job `job_number`)
    holding 102     job_number       uint16: 0 = move to `target`, 1 home, 2 pick, 3 place
    holding 103     speed_override   uint16 %, 0..100 (level; 0 stops motion without switching servos off)
    holding 104     alarm_reset      uint16 (rising edge of nonzero clears the alarm)
    holding 105     hold             uint16 0/1 (level): 1 pauses motion, 0 resumes
    holding 110..121 target          6 x float32 rad, the goal of job 0

Alarm codes (the simulator's own): 4100 start refused (servos off or e-stop), 4101 goal outside the joint
limits, 4102 unknown job number.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass, field

from gatewayd.model import Encoding, Register, Table
from tools.sim.server import SimServer

AXES = ("S", "L", "U", "R", "B", "T")
# Joint speed limits (rad/s) of the order of the HC10's published ones (130, 130, 180, 180, 250, 250 deg/s).
MAX_SPEED = tuple(math.radians(d) for d in (130.0, 130.0, 180.0, 180.0, 250.0, 250.0))
# The simulator's joint limits (rad), symmetric; a real installation's limits differ.
LIMITS = tuple(math.radians(d) for d in (210.0, 180.0, 180.0, 210.0, 180.0, 210.0))
JOBS: dict[int, tuple[float, ...]] = {
    1: (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # home
    2: (0.5, 0.6, -0.4, 0.0, 1.1, 0.0),  # pick (above the conveyor's packing station)
    3: (-0.8, 0.5, -0.3, 0.0, 1.2, 0.0),  # place (the box)
}

JOINTS = Register(Table.INPUT, 0, Encoding.FLOAT32)
VELOCITIES = Register(Table.INPUT, 12, Encoding.FLOAT32)
STATUS = Register(Table.INPUT, 24, Encoding.UINT16)
ALARM_CODE = Register(Table.INPUT, 25, Encoding.UINT16)
JOB = Register(Table.INPUT, 26, Encoding.UINT16)
OVERRIDE_ACTUAL = Register(Table.INPUT, 27, Encoding.UINT16)
HEARTBEAT = Register(Table.INPUT, 28, Encoding.UINT16)
SERVO_ON = Register(Table.HOLDING, 100, Encoding.UINT16)
START_JOB = Register(Table.HOLDING, 101, Encoding.UINT16)
JOB_NUMBER = Register(Table.HOLDING, 102, Encoding.UINT16)
SPEED_OVERRIDE = Register(Table.HOLDING, 103, Encoding.UINT16)
ALARM_RESET = Register(Table.HOLDING, 104, Encoding.UINT16)
HOLD = Register(Table.HOLDING, 105, Encoding.UINT16)
TARGET = Register(Table.HOLDING, 110, Encoding.FLOAT32)

# Status word bits.
SERVO_BIT, RUNNING_BIT, ALARM_BIT, ESTOP_BIT, IN_POSITION_BIT, REMOTE_BIT, HOLD_BIT = range(7)

ALARM_START_REFUSED, ALARM_LIMITS, ALARM_UNKNOWN_JOB = 4100, 4101, 4102


@dataclass
class Hc10Model:
    """The arm's controller logic and joint-interpolated motion (all joints arrive together), in fixed steps."""

    joints: list[float] = field(default_factory=lambda: [0.0] * 6)
    velocities: list[float] = field(default_factory=lambda: [0.0] * 6)
    goal: list[float] | None = None
    servo_request: bool = False
    servo: bool = False
    estop: bool = False
    hold: bool = False
    override: int = 0  # percent
    alarm: int = 0
    job: int = 0
    heartbeat: int = 0

    @property
    def moving(self) -> bool:
        return self.goal is not None and self.servo and not self.hold and self.override > 0

    @property
    def in_position(self) -> bool:
        return self.goal is None

    @property
    def status(self) -> int:
        bits = (
            (SERVO_BIT, self.servo),
            (RUNNING_BIT, self.moving),
            (ALARM_BIT, self.alarm != 0),
            (ESTOP_BIT, self.estop),
            (IN_POSITION_BIT, self.in_position),
            (REMOTE_BIT, True),
            (HOLD_BIT, self.hold),
        )
        return sum(1 << bit for bit, on in bits if on)

    def start(self, job: int, target: list[float]) -> None:
        """A start_job edge: accept the job and its goal, or raise the alarm that says why not."""
        if not self.servo or self.estop:
            self.alarm = ALARM_START_REFUSED
            return
        goal = list(target) if job == 0 else list(JOBS.get(job, ()))
        if not goal:
            self.alarm = ALARM_UNKNOWN_JOB
            return
        if any(not math.isfinite(q) or abs(q) > limit for q, limit in zip(goal, LIMITS, strict=True)):
            self.alarm = ALARM_LIMITS
            return
        self.job, self.goal = job, goal

    def reset_alarm(self) -> None:
        """An alarm_reset edge."""
        self.alarm = 0

    def step(self, dt: float) -> None:
        """Advance servos and motion by `dt` seconds."""
        self.servo = self.servo_request and not self.estop and (self.servo or self.alarm == 0)
        if not self.servo:
            self.goal = None  # servos off (or e-stop) end the motion where the arm stands
        self.velocities = [0.0] * 6
        if self.moving and self.goal is not None:
            scale = self.override / 100.0
            delta = [g - q for g, q in zip(self.goal, self.joints, strict=True)]
            duration = max(abs(d) / (v * scale) for d, v in zip(delta, MAX_SPEED, strict=True))
            if duration <= dt:
                self.joints, self.goal = list(self.goal), None
            else:
                self.velocities = [d / duration for d in delta]
                self.joints = [q + v * dt for q, v in zip(self.joints, self.velocities, strict=True)]
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF


class Hc10Sim(SimServer):
    """The HC10 arm as a Modbus TCP server; `tick` seconds per controller cycle (None: only `advance()`)."""

    def __init__(
        self, *, host: str = "127.0.0.1", port: int = 0, unit: int = 1, tick: float | None = 0.02
    ) -> None:
        super().__init__(host=host, port=port, units=(unit,), size=128)
        self.model = Hc10Model()
        self.tick = tick
        self._ticker: asyncio.Task[None] | None = None
        self._edges = {START_JOB.address: False, ALARM_RESET.address: False}

    async def start(self) -> None:
        await super().start()
        await self.publish()
        if self.tick is not None:
            self._ticker = asyncio.create_task(self._run(self.tick), name=f"hc10 tick :{self.port}")

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None
        await super().stop()

    def press_estop(self, pressed: bool = True) -> None:
        """Fault injection: the e-stop circuit opens (servos drop, motion ends) or closes again."""
        self.model.estop = pressed

    async def advance(self, dt: float) -> None:
        """One controller cycle of `dt` seconds: read the level commands, step the model, publish."""
        m = self.model
        m.servo_request = bool(await self.get(SERVO_ON))
        m.hold = bool(await self.get(HOLD))
        m.override = max(0, min(100, int(await self.get(SPEED_OVERRIDE))))
        m.step(dt)
        await self.publish()

    async def publish(self) -> None:
        """Write the model's state into the input registers."""
        m = self.model
        for i, (q, v) in enumerate(zip(m.joints, m.velocities, strict=True)):
            await self.set(_nth(JOINTS, i), q)
            await self.set(_nth(VELOCITIES, i), v)
        await self.set_words(Table.INPUT, STATUS.address, (m.status, m.alarm, m.job, m.override, m.heartbeat))

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        # start_job and alarm_reset act on the rising edge of what the client writes.
        if table is not Table.HOLDING:
            return
        for register, seen in list(self._edges.items()):
            if not address <= register < address + len(values):
                continue
            on = values[register - address] != 0
            self._edges[register] = on
            if not on or seen:
                continue
            if register == START_JOB.address:
                target = [float(await self.get(_nth(TARGET, i))) for i in range(6)]
                self.model.start(int(await self.get(JOB_NUMBER)), target)
            else:
                self.model.reset_alarm()
            await self.publish()

    async def _run(self, tick: float) -> None:
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            due += tick
            await asyncio.sleep(max(0.0, due - loop.time()))
            await self.advance(tick)


def _nth(register: Register, i: int) -> Register:
    """The i-th of consecutive values starting at `register`."""
    return Register(register.table, register.address + i * register.encoding.words, register.encoding)
