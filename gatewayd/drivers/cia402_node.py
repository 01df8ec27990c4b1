"""One CiA 402 drive on a CANopen bus: boot and PDO configuration by SDO, PDOs, heartbeat, EMCY, state machine.

gatewayd's fixed PDO plan (built by cia402_plan.py, written at every boot, read back to check it took):

    RPDO1  0x200+id  controlword 0x6040 (16) + target velocity 0x60FF (32)      type 255, or 1 in mode 9 with SYNC
    TPDO1  0x180+id  statusword 0x6041 (16) + velocity actual 0x606C (32)       type 1 with SYNC, else 255
    TPDO2  0x280+id  position actual 0x6064 (32)                                 + event timer, inhibit time
    other RPDOs/TPDOs the EDS has: disabled (COB-ID bit 31)

Boot: NMT reset communication → boot-up message → SDO: heartbeat producer 0x1017, consumer 0x1016.1 on
gatewayd's heartbeat, PDOs, mode 0x6060, controlword 0, target 0 → read every value back → NMT start. A boot-up
message at any other time means the drive rebooted: the owner is told and reconfigures this drive alone.

Every callback here runs on the event loop (canopen's `notify`, fed by the CAN edge); SDO transfers run in
`asyncio.to_thread`, one at a time per drive, and touch no state.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import Callable
from typing import Any, Protocol

import canopen
import structlog

from gatewayd.codecs import cia402 as sw
from gatewayd.drivers.canopen_bus import NMT_RESET_COMMUNICATION, NMT_START, CanopenNetwork
from gatewayd.drivers.cia402_plan import Plan, Write, configuration, final_values
from gatewayd.errors import DeviceError, DeviceTimeout, TransportError
from gatewayd.model import Value
from gatewayd.protocols.cia402 import DriveSettings, NodeSpec

log = structlog.get_logger()


class Owner(Protocol):
    """What a Drive tells the device driver that owns it (all on the loop)."""

    def drive_sample(self, role: str, slot: int, values: dict[str, Value], stamp: float,
                     changed: bool = False) -> None: ...

    def drive_lost(self, role: str, reason: str) -> None: ...

    def drive_rebooted(self, role: str) -> None: ...


class Drive:
    """One node; `goal` changes only by an explicit command (`set_goal`, `fault_reset`) or toward safety."""

    def __init__(self, spec: NodeSpec, settings: DriveSettings, od: canopen.ObjectDictionary,
                 net: CanopenNetwork, owner: Owner) -> None:
        self.spec = spec
        self.role = spec.role
        self.id = spec.node
        self.settings = settings
        self.od = od
        self.plan = Plan.of(od)
        self.net = net
        self.owner = owner
        self.state = sw.State.NOT_READY
        self.statusword = 0
        self.goal = sw.Goal.OFF
        self.target = 0.0  # rad/s at the wheel, as commanded
        self.fault_code = 0
        self.fault_text = ""
        self.booted = False
        self.alive = False
        self.bad_frames = 0
        self.emcys = 0
        self.boots = 0
        self._cw = sw.CW_DISABLE_VOLTAGE
        self._resetting = False
        self._remote: canopen.RemoteNode | None = None
        self._sdo_lock = asyncio.Lock()
        self._bootup: asyncio.Future[None] | None = None
        self._watchdog: asyncio.TimerHandle | None = None
        self._subscribed: list[tuple[int, Callable[[int, bytearray, float], None]]] = []
        self._tasks: set[asyncio.Task[None]] = set()
        self._log = log.bind(node=self.id, role=self.role)
        # The hot path's constants: point keys, and increments -> rad (or rad/s) at the wheel, sign included.
        self._k_statusword, self._k_state = f"{self.role}.statusword", f"{self.role}.state"
        self._k_velocity, self._k_position = f"{self.role}.velocity", f"{self.role}.position"
        self._scale = sw.from_counts(1, settings.encoder_cpr, settings.gear_ratio, spec.invert)

    # -- boot -----------------------------------------------------------------------------------------------

    def subscribe(self) -> None:
        """Listen for this node's heartbeat, EMCY and TPDOs on the (re)opened network."""
        self.unsubscribe()
        for cob, callback in ((0x700 + self.id, self._heartbeat), (0x080 + self.id, self._emcy),
                              (0x180 + self.id, self._tpdo1), (0x280 + self.id, self._tpdo2)):
            self.net.subscribe(cob, callback)
            self._subscribed.append((cob, callback))

    def unsubscribe(self) -> None:
        """Stop listening (close, or before subscribing to a new network)."""
        for cob, callback in self._subscribed:
            self.net.unsubscribe(cob, callback)
        self._subscribed.clear()
        if self._watchdog is not None:
            self._watchdog.cancel()
            self._watchdog = None

    def detach(self) -> None:
        """Forget the network (closed or lost): no more listening, sending or heartbeat watching."""
        self.unsubscribe()
        self.booted = False
        self.alive = False
        for task in list(self._tasks):
            task.cancel()

    async def boot(self, reset: bool = True) -> None:
        """Reset communication (unless the node just booted), configure, verify, start. Raises on failure."""
        self.booted = False
        self.goal = sw.Goal.OFF
        self.target = 0.0
        self._remote = self.net.node(self.id, self.od)
        if reset:
            loop = asyncio.get_running_loop()
            self._bootup = loop.create_future()
            self.net.nmt(NMT_RESET_COMMUNICATION, self.id)
            try:
                await asyncio.wait_for(self._bootup, self.settings.boot_timeout)
            except TimeoutError:
                raise DeviceTimeout(f"node {self.id} ({self.role}): no boot-up message "
                                    f"{self.settings.boot_timeout:g} s after reset communication") from None
            finally:
                self._bootup = None
        writes = configuration(self.plan, self.od, self.id, self.settings, self.net.config)
        for index, sub, value in writes:
            await self.sdo_write(index, sub, value)
        await self._verify(writes)
        self.net.nmt(NMT_START, self.id)
        self.statusword = int(await self.sdo_read(sw.STATUSWORD, 0))
        self._enter(sw.state_of(self.statusword))
        self.booted = True
        self.alive = True
        self.boots += 1
        self._arm_watchdog()
        self._log.info("drive booted", state=self.state.value, boots=self.boots)
        self.send()

    async def _verify(self, writes: list[Write]) -> None:
        for (index, sub), value in final_values(writes).items():
            got = int(await self.sdo_read(index, sub))
            if got != value:
                raise DeviceError(f"node {self.id} ({self.role}): 0x{index:04X}.{sub} reads 0x{got:X} after "
                                  f"writing 0x{value:X}")

    # -- SDO ------------------------------------------------------------------------------------------------

    def _var(self, index: int, sub: int) -> Any:
        obj = self.od[index]
        return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]

    async def sdo_read(self, index: int, sub: int) -> int | float | bool | str:
        """One object's value, decoded with the EDS's data type."""
        data = await self._transfer("upload", index, sub)
        value: int | float | bool | str = self._var(index, sub).decode_raw(data)
        return value

    async def sdo_write(self, index: int, sub: int, value: int) -> None:
        """Write one object, encoded with the EDS's data type."""
        await self._transfer("download", index, sub, self._var(index, sub).encode_raw(value))

    async def _transfer(self, op: str, index: int, sub: int, data: bytes | None = None) -> bytes:
        remote = self._remote
        if remote is None:
            raise TransportError(f"node {self.id} is not attached")
        what = f"node {self.id} ({self.role}) SDO {op} 0x{index:04X}.{sub}"
        async with self._sdo_lock:
            try:
                if data is None:
                    result: bytes = await asyncio.to_thread(remote.sdo.upload, index, sub)
                    return result
                await asyncio.to_thread(remote.sdo.download, index, sub, data)
                return b""
            except canopen.SdoCommunicationError as exc:
                raise DeviceTimeout(f"{what}: {exc}") from exc
            except canopen.SdoAbortedError as exc:
                raise DeviceError(f"{what}: {exc}", exc.code) from exc

    # -- what the drive sends -------------------------------------------------------------------------------

    def _heartbeat(self, cob: int, data: bytearray, stamp: float) -> None:
        if len(data) != 1:
            self._bad("heartbeat", data)
            return
        if data[0] & 0x7F == 0:
            self._booted_up()
            return
        self._arm_watchdog()
        if self.booted and not self.alive:
            self.alive = True
            self._log.info("drive heartbeat back")

    def _booted_up(self) -> None:
        if self._bootup is not None and not self._bootup.done():
            self._bootup.set_result(None)
            return
        if not self.booted:
            return  # booting: the reset we sent, or a second boot-up; the running boot handles it
        self._log.warning("drive rebooted")
        self.booted = False
        self.goal = sw.Goal.OFF
        self.target = 0.0
        self.owner.drive_rebooted(self.role)

    def _arm_watchdog(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
        loop = asyncio.get_running_loop()
        self._watchdog = loop.call_later(self.settings.heartbeat_timeout, self._heartbeat_lost)

    def _heartbeat_lost(self) -> None:
        self._watchdog = None
        if not self.booted or not self.alive:
            return
        self.alive = False
        reason = f"node {self.id} ({self.role}): no heartbeat for {self.settings.heartbeat_timeout:g} s"
        self._log.error("drive heartbeat lost")
        self.owner.drive_lost(self.role, reason)

    def _emcy(self, cob: int, data: bytearray, stamp: float) -> None:
        if len(data) != 8:
            self._bad("EMCY", data)
            return
        code, register = struct.unpack_from("<HB", data)
        self.emcys += 1
        if code == 0:
            self._log.info("drive emcy reset")
            return
        self.fault_code = code
        self.fault_text = f"{sw.emcy_text(code)}, error register 0x{register:02X}"
        self._log.warning("drive emcy", code=f"0x{code:04X}", register=f"0x{register:02X}", text=self.fault_text)
        self.owner.drive_sample(self.role, -1, self._fault_values(), stamp)

    def _tpdo1(self, cob: int, data: bytearray, stamp: float) -> None:
        """Statusword + velocity: the hot path (one unpack, one multiply; state keys only on a change)."""
        try:
            statusword, counts = self.plan.tpdo1.decode(data)
        except ValueError:
            self._bad("TPDO1", data)
            return
        velocity = counts * self._scale or 0.0  # `or`: no -0.0 from an inverted drive at rest
        if statusword == self.statusword:
            self.owner.drive_sample(self.role, 1, {self._k_velocity: velocity}, stamp)
            return
        self.statusword = int(statusword)
        self._enter(sw.state_of(self.statusword))
        self.owner.drive_sample(self.role, 1, {self._k_statusword: self.statusword, self._k_state: self.state.value,
                                               self._k_velocity: velocity}, stamp, changed=True)

    def _tpdo2(self, cob: int, data: bytearray, stamp: float) -> None:
        try:
            (counts,) = self.plan.tpdo2.decode(data)
        except ValueError:
            self._bad("TPDO2", data)
            return
        self.owner.drive_sample(self.role, 2, {self._k_position: counts * self._scale or 0.0}, stamp)

    def _bad(self, what: str, data: bytearray) -> None:
        self.bad_frames += 1
        if self.bad_frames == 1 or self.bad_frames % 1000 == 0:
            self._log.warning("drive bad frame", frame=what, length=len(data), count=self.bad_frames)

    def _fault_values(self) -> dict[str, Value]:
        return {f"{self.role}.fault": self.fault_code, f"{self.role}.fault_text": self.fault_text}

    # -- state machine --------------------------------------------------------------------------------------

    def _enter(self, state: sw.State) -> None:
        old = self.state
        if state is old:
            return
        self.state = state
        self._log.info("drive state", state=state.value, was=old.value)
        if state in (sw.State.FAULT, sw.State.FAULT_REACTION):
            self.goal = sw.Goal.OFF
            self.target = 0.0
            if state is sw.State.FAULT and sw.ERROR_CODE in self.od and self.booted:
                task = asyncio.get_running_loop().create_task(self._read_fault())
                self._tasks.add(task)  # held: the loop keeps only weak references to tasks
                task.add_done_callback(self._tasks.discard)
        elif state is sw.State.SWITCH_ON_DISABLED:
            self._resetting = False
            if old in (sw.State.FAULT, sw.State.FAULT_REACTION):
                self.fault_code, self.fault_text = 0, ""
                self.owner.drive_sample(self.role, -1, self._fault_values(), 0.0)
            if self.goal is sw.Goal.QUICK_STOP or (self.goal is sw.Goal.ENABLED and old is not sw.State.NOT_READY):
                self.goal = sw.Goal.OFF  # stopped by itself or by a quick stop: stays off until ROS enables
        if self.booted:
            self.send()

    async def _read_fault(self) -> None:
        try:
            code = int(await self.sdo_read(sw.ERROR_CODE, 0))
        except (DeviceTimeout, DeviceError, TransportError) as exc:
            self._log.warning("drive fault unread", error=str(exc))
            return
        if code and code != self.fault_code:
            self.fault_code = code
            self.fault_text = sw.emcy_text(code)
            self.owner.drive_sample(self.role, -1, self._fault_values(), 0.0)

    def set_goal(self, goal: sw.Goal) -> None:
        """Drive toward `goal` from now on; enabling starts from zero velocity."""
        if goal is sw.Goal.ENABLED and self.goal is not sw.Goal.ENABLED:
            self.target = 0.0
        if goal is not sw.Goal.ENABLED:
            self.target = 0.0
        self.goal = goal
        self.send()

    def fault_reset(self) -> None:
        """Send the fault reset edge (bit 7) while the drive is in FAULT; the goal stays OFF."""
        if self.state is sw.State.FAULT:
            self._resetting = True
            self.goal = sw.Goal.OFF
            self.send()

    def set_velocity(self, rad_per_s: float) -> bool:
        """Command a wheel speed; True when the drive is enabled and will follow it (else it stays 0)."""
        following = self.goal is sw.Goal.ENABLED and self.state is sw.State.ENABLED
        self.target = rad_per_s if following else 0.0
        self.send()
        return following or rad_per_s == 0.0

    def send(self) -> None:
        """Send RPDO1 now: the controlword for the goal and the target velocity (0 unless enabled)."""
        if not self.booted:
            return
        if self._resetting:
            self._cw = sw.CW_FAULT_RESET
        else:
            step = sw.next_controlword(self.state, self.goal)
            self._cw = step if step is not None else sw.holding_controlword(self.state, self.goal)
        moving = self.goal is sw.Goal.ENABLED and self.state is sw.State.ENABLED
        try:
            counts = sw.to_counts(self.target if moving else 0.0, self.settings.encoder_cpr,
                                  self.settings.gear_ratio, self.spec.invert)
            frame = self.plan.rpdo.encode(self._cw, counts)
        except (ValueError, struct.error):
            # The group refuses such targets before they get here; should one slip through, stop, never hold.
            self._log.warning("drive target out of range; sending zero", target=self.target)
            self.target = 0.0
            frame = self.plan.rpdo.encode(self._cw, 0)
        with contextlib.suppress(TransportError):  # the link reports its own loss
            self.net.link.send(0x200 + self.id, frame)

    def status(self) -> dict[str, Any]:
        """JSON-ready state and counters."""
        return {"node": self.id, "state": self.state.value, "goal": self.goal.value, "booted": self.booted,
                "alive": self.alive, "boots": self.boots, "emcy": self.emcys, "bad_frames": self.bad_frames,
                "fault": self.fault_code}
