"""The HC10 arm simulator: a plausible cobot Modbus map (our own, not Yaskawa's) with joint motion to targets.

Register map (zero-based protocol addresses; docs/devices/hc10.md is the reference, the command block's
handshake included). A real HC10 on a YRC1000 exposes whatever its integrator mapped (MotoPlus or the
controller's I/O and register mapping); this is the simulator's own layout, used by the demo map (0..28,
100..121) and the `yaskawa_hc10_modbus` profile (all of it).

    input 0..11     joints           6 x float32 rad, axes S L U R B T
    input 12..23    velocities       6 x float32 rad/s
    input 24        status           uint16 bits: 0 servo_on, 1 running, 2 alarm, 3 estop, 4 in_position,
                                     5 remote, 6 hold, 7 busy (a command block executes)
    input 25        alarm_code       uint16, 0 = none (codes below)
    input 26        job              uint16, job of the last accepted start
    input 27        speed_override   uint16 %, in effect
    input 28        heartbeat        uint16, +1 every controller cycle
    input 30..41    tcp              6 x float32: x, y, z (m), rx, ry, rz (rad) of the flange (`tcp_pose`)
    input 42        accepted_id      uint16: cmd_id of the last command block taken (accepted or rejected)
    input 43        done_id          uint16: cmd_id of the last command block that finished
    input 44        cmd_state        uint16, of command accepted_id: 0 none yet, 1 executing, 2 done,
                                     3 rejected, 4 aborted
    input 45        cmd_error        uint16: why command accepted_id was rejected or aborted, else 0
    holding 100     servo_on         uint16 0/1 (level): 1 switches the servos on, 0 off
    holding 101     start_job        uint16 (rising edge of nonzero starts job `job_number`)
    holding 102     job_number       uint16: 0 = move to `target`, 1 home, 2 pick, 3 place
    holding 103     speed_override   uint16 %, 0..100 (level; 0 stops motion without switching servos off)
    holding 104     alarm_reset      uint16 (rising edge of nonzero clears the alarm)
    holding 105     hold             uint16 0/1 (level): 1 pauses motion, 0 resumes
    holding 110..121 target          6 x float32 rad, the goal of job 0
    holding 130     cmd_action       uint16: 1 move to cmd_target, 2 run job cmd_job, 3 stop, 4 reset alarm
    holding 131     cmd_job          uint16: for action 2, 1 home, 2 pick, 3 place
    holding 132..143 cmd_target      6 x float32 rad, for action 1
    holding 144     cmd_id           uint16: changing it to a nonzero id other than accepted_id submits

Alarm codes (the simulator's own): 4100 start refused (servos off or e-stop), 4101 goal outside the joint
limits, 4102 unknown job number. cmd_error adds 4103 unknown action, 4104 servos off or e-stop while
executing, 4105 taken over by a legacy start_job; a block command never raises the alarm itself.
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
TCP = Register(Table.INPUT, 30, Encoding.FLOAT32)
ACCEPTED_ID = Register(Table.INPUT, 42, Encoding.UINT16)
DONE_ID = Register(Table.INPUT, 43, Encoding.UINT16)
CMD_STATE = Register(Table.INPUT, 44, Encoding.UINT16)
CMD_ERROR = Register(Table.INPUT, 45, Encoding.UINT16)
SERVO_ON = Register(Table.HOLDING, 100, Encoding.UINT16)
START_JOB = Register(Table.HOLDING, 101, Encoding.UINT16)
JOB_NUMBER = Register(Table.HOLDING, 102, Encoding.UINT16)
SPEED_OVERRIDE = Register(Table.HOLDING, 103, Encoding.UINT16)
ALARM_RESET = Register(Table.HOLDING, 104, Encoding.UINT16)
HOLD = Register(Table.HOLDING, 105, Encoding.UINT16)
TARGET = Register(Table.HOLDING, 110, Encoding.FLOAT32)
CMD_ACTION = Register(Table.HOLDING, 130, Encoding.UINT16)
CMD_JOB = Register(Table.HOLDING, 131, Encoding.UINT16)
CMD_TARGET = Register(Table.HOLDING, 132, Encoding.FLOAT32)
CMD_ID = Register(Table.HOLDING, 144, Encoding.UINT16)

# Status word bits.
SERVO_BIT, RUNNING_BIT, ALARM_BIT, ESTOP_BIT, IN_POSITION_BIT, REMOTE_BIT, HOLD_BIT, BUSY_BIT = range(8)

ALARM_START_REFUSED, ALARM_LIMITS, ALARM_UNKNOWN_JOB = 4100, 4101, 4102
# cmd_error codes beyond the alarm codes.
UNKNOWN_ACTION, SERVO_LOST, TAKEN_OVER = 4103, 4104, 4105

# cmd_action and cmd_state values of the command block.
MOVE, RUN_JOB, STOP, RESET = 1, 2, 3, 4
NO_COMMAND, EXECUTING, DONE, REJECTED, ABORTED = range(5)

# Lengths (m) of the simplified kinematic model: base to shoulder, L arm, U arm (elbow to wrist centre),
# wrist centre to flange.
H, A2, A3, D6 = 0.275, 0.700, 0.500, 0.162


def tcp_pose(joints: list[float]) -> tuple[float, float, float, float, float, float]:
    """x, y, z, rx, ry, rz of the flange in the base frame, by docs/devices/hc10.md's simplified model: a
    plausible pose that moves with the joints, not the HC10's real kinematics."""
    s, lower, upper, roll, bend, twist = joints
    elevation = upper - lower  # of the forearm above the horizontal
    pitch = elevation - bend  # of the tool
    reach = A2 * math.sin(lower) + A3 * math.cos(elevation) + D6 * math.cos(pitch)
    z = H + A2 * math.cos(lower) + A3 * math.sin(elevation) + D6 * math.sin(pitch)
    return reach * math.cos(s), reach * math.sin(s), z, roll + twist, -pitch, s


def _goal(job: int, target: list[float]) -> tuple[list[float], int]:
    """The goal of job `job` (0: `target`) and 0, or [] and the alarm code that refuses it."""
    goal = list(target) if job == 0 else list(JOBS.get(job, ()))
    if not goal:
        return [], ALARM_UNKNOWN_JOB
    if any(not math.isfinite(q) or abs(q) > limit for q, limit in zip(goal, LIMITS, strict=True)):
        return [], ALARM_LIMITS
    return goal, 0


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
    # The command block's handshake.
    accepted_id: int = 0
    done_id: int = 0
    cmd_state: int = NO_COMMAND
    cmd_error: int = 0

    @property
    def moving(self) -> bool:
        return self.goal is not None and self.servo and not self.hold and self.override > 0

    @property
    def in_position(self) -> bool:
        return self.goal is None

    @property
    def executing(self) -> bool:
        """A command block's move or job is under way (paused by hold or override 0 included)."""
        return self.cmd_state == EXECUTING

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
            (BUSY_BIT, self.executing),
        )
        return sum(1 << bit for bit, on in bits if on)

    def start(self, job: int, target: list[float]) -> None:
        """A start_job edge: accept the job and its goal, or raise the alarm that says why not. Either way a
        command block executing ends ABORTED (taken over, or by the alarm)."""
        goal, alarm = _goal(job, target) if self.servo and not self.estop else ([], ALARM_START_REFUSED)
        if alarm:
            self.alarm = alarm
            self._end(ABORTED, alarm)
            return
        self._end(ABORTED, TAKEN_OVER)
        self.job, self.goal = job, goal

    def reset_alarm(self) -> None:
        """An alarm_reset edge."""
        self.alarm = 0

    def submit(self, cmd_id: int, action: int, job: int, target: list[float]) -> None:
        """A new cmd_id in the command block: take the command (`accepted_id`); a stop, a reset or a rejected
        command is finished at once (`done_id`). A command executing is replaced: its motion ends and it never
        gets a done_id of its own."""
        if self.executing:
            self.goal = None
        # Taken: executing until it ends (at once for a stop, a reset or a rejection).
        self.accepted_id, self.cmd_state, self.cmd_error = cmd_id, EXECUTING, 0
        if action in (MOVE, RUN_JOB):
            goal, error = self._block_goal(action, job, target)
            if error:
                self._end(REJECTED, error)
            else:
                self.job, self.goal = (0 if action == MOVE else job), goal
        elif action == STOP:
            self.goal = None  # the arm stands where it is
            self._end(DONE)
        elif action == RESET:
            self.reset_alarm()
            self._end(DONE)
        else:
            self._end(REJECTED, UNKNOWN_ACTION)

    def _block_goal(self, action: int, job: int, target: list[float]) -> tuple[list[float], int]:
        """The goal of a move or job command and 0, or [] and why it is rejected (no alarm is raised)."""
        if not self.servo or self.estop:
            return [], ALARM_START_REFUSED
        if action == MOVE:
            return _goal(0, target)
        return _goal(job, []) if job else ([], ALARM_UNKNOWN_JOB)

    def _end(self, state: int, error: int = 0) -> None:
        """Command accepted_id, if executing, has finished: DONE, REJECTED, or ABORTED (its motion ends)."""
        if self.executing:
            if state == ABORTED:
                self.goal = None
            self.done_id, self.cmd_state, self.cmd_error = self.accepted_id, state, error

    def step(self, dt: float) -> None:
        """Advance servos and motion by `dt` seconds."""
        self.servo = self.servo_request and not self.estop and (self.servo or self.alarm == 0)
        if not self.servo and self.goal is not None:
            self.goal = None  # servos off (or e-stop) end the motion where the arm stands
            self._end(ABORTED, SERVO_LOST)
        self.velocities = [0.0] * 6
        if self.moving and self.goal is not None:
            scale = self.override / 100.0
            delta = [g - q for g, q in zip(self.goal, self.joints, strict=True)]
            duration = max(abs(d) / (v * scale) for d, v in zip(delta, MAX_SPEED, strict=True))
            if duration <= dt:
                self.joints, self.goal = list(self.goal), None
                self._end(DONE)
            else:
                self.velocities = [d / duration for d in delta]
                self.joints = [q + v * dt for q, v in zip(self.joints, self.velocities, strict=True)]
        self.heartbeat = (self.heartbeat + 1) & 0xFFFF


class Hc10Sim(SimServer):
    """The HC10 arm as a Modbus TCP server; `tick` seconds per controller cycle (None: only `advance()`)."""

    def __init__(
        self, *, host: str = "127.0.0.1", port: int = 0, unit: int = 1, tick: float | None = 0.02
    ) -> None:
        super().__init__(host=host, port=port, units=(unit,), size=160)
        self.model = Hc10Model()
        self.tick = tick
        self.cmd_id_writes: list[int] = []  # every value a client wrote to cmd_id, in order (for tests)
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
        for i, value in enumerate(tcp_pose(m.joints)):
            await self.set(_nth(TCP, i), value)
        await self.set_words(Table.INPUT, ACCEPTED_ID.address, (m.accepted_id, m.done_id, m.cmd_state, m.cmd_error))

    async def on_write(self, unit: int, table: Table, address: int, values: tuple[int, ...]) -> None:
        # start_job and alarm_reset act on the rising edge of what the client writes, the command block on
        # a new cmd_id (the block is read from the table: it was written before cmd_id, or with it).
        if table is not Table.HOLDING:
            return
        if address <= CMD_ID.address < address + len(values):
            await self._command(values[CMD_ID.address - address])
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

    async def _command(self, cmd_id: int) -> None:
        previous = self.cmd_id_writes[-1] if self.cmd_id_writes else 0
        self.cmd_id_writes.append(cmd_id)
        if cmd_id in (0, previous, self.model.accepted_id):
            return  # no command, the same id written again, or the command already taken
        target = [float(await self.get(_nth(CMD_TARGET, i))) for i in range(6)]
        self.model.submit(cmd_id, int(await self.get(CMD_ACTION)), int(await self.get(CMD_JOB)), target)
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
