"""The CiA 402 device driver: one drive (`cia402_drive`) or a differential drive of two (`diff_drive`).

Point keys (the fields config builds, docs/devices/canopen.md):

    state    <role>.velocity (rad/s)  <role>.position (rad)  <role>.state  <role>.statusword
             <role>.fault (0x603F / EMCY code)  <role>.fault_text  enabled (every drive operation enabled)
             sdo.<name> (SDO-polled values)
    command  diff_drive: linear (m/s) + angular (rad/s), or left + right (rad/s); cia402_drive: drive.velocity
    control  enable  disable  quick_stop  fault_reset  (acted on when true)

An inverted drive (`invert: true`) is negated both ways here, so ROS sees both wheels turning forward alike.

Safety: `halt` (deadman, shutdown), a drive's heartbeat loss and a drive's reboot all quick-stop every drive
of the device with zero velocity; after that, as after any fault, nothing moves until ROS sends `enable`
(and `fault_reset` first for a drive in FAULT). A rebooted drive is reconfigured on its own, never re-enabled.

Samples: without SYNC, each TPDO publishes its values at once; with SYNC, the TPDOs of one SYNC cycle are
gathered and published as one snapshot when the last of them is in.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Mapping
from typing import Any

import canopen
import structlog

from gatewayd.codecs import cia402 as sw
from gatewayd.drivers.canio import BatchSink
from gatewayd.drivers.canopen_bus import CanopenNetwork
from gatewayd.drivers.cia402_node import Drive
from gatewayd.errors import DeviceError, DeviceTimeout, TransportError
from gatewayd.model import CanopenBus, Device, Quality, Result, Value
from gatewayd.protocols.cia402 import DriveSettings
from gatewayd.ratelog import RateLimitedLog
from gatewayd.types import Sink

log = structlog.get_logger()

CONTROL_KEYS = ("quick_stop", "disable", "fault_reset", "enable")  # the order they are acted on
TPDOS_PER_DRIVE = 2


def canopen_network(bus: CanopenBus) -> CanopenNetwork:
    """The SampleBus of a `kind: canopen` bus: its network, making CiA 402 drivers."""
    return CanopenNetwork(bus, DriveGroup)


class DriveGroup:
    """The SampleDriver of a diff_drive or cia402_drive device (gatewayd.types.SampleDriver)."""

    def __init__(self, device: Device, net: CanopenNetwork) -> None:
        self.device = device
        self.net = net
        self.settings = DriveSettings.of(device)
        self.drives: dict[str, Drive] = {}
        self.incomplete_cycles = 0
        self.sdo_errors = 0
        self._sink: Sink | None = None
        self._batch: BatchSink | None = None
        self._pending: dict[str, Value] = {}
        self._seen: set[tuple[str, int]] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._closed = False
        self._listening = False
        self._was_enabled = False
        self.speed_limit: float | None = self.settings.max_wheel_speed  # rad/s at the wheel; EDS default at start
        self._log = log.bind(device=device.name)
        self._limited = RateLimitedLog(self._log, 5.0)  # commands repeat at the writer's rate

    # -- lifecycle ------------------------------------------------------------------------------------------

    async def start(self, sink: Sink) -> None:
        """Open the bus if needed, boot and configure every drive (one after the other), then publish."""
        # Through a BatchSink: the TPDOs one wake-up of the link delivers publish each segment once.
        self._batch = BatchSink(sink, self.net.link)
        self._sink = self._batch
        self._closed = False
        await self.net.open()
        if not self._listening:
            self.net.on_sync(self._on_sync)
            self.net.on_lost(self._bus_lost)
            self._listening = True
        for drive in self.drives.values():
            drive.detach()
        self.drives = {}
        limits: list[float] = []
        for spec in self.settings.drives:
            od = await asyncio.to_thread(canopen.import_od, str(spec.eds_file), spec.node)
            drive = Drive(spec, self.settings, od, self.net, self)
            drive.subscribe()
            self.drives[spec.role] = drive
            if (limit := eds_speed_limit(od, self.settings.encoder_cpr, self.settings.gear_ratio)) is not None:
                limits.append(limit)
        if self.settings.max_wheel_speed is None and limits:
            self.speed_limit = min(limits)  # the map sets none: the slowest drive's own maximum
        self._was_enabled = False
        for drive in self.drives.values():
            await drive.boot()
        sink.publish(self._snapshot(), time.time())

    async def cycle(self) -> None:
        """Every poll: keep the RPDOs coming without SYNC (with SYNC they follow each SYNC), poll SDO values."""
        if not self.net.up:
            raise TransportError(f"CANopen bus {self.net.config.name} is down")
        if self.net.config.sync is None:
            for drive in self.drives.values():
                drive.send()
        values: dict[str, Value] = {}
        for poll in self.settings.sdo:
            polled = self.drives.get(poll.role)
            if polled is None or not polled.booted:
                continue
            try:
                raw = await polled.sdo_read(poll.index, poll.subindex)
            except (DeviceTimeout, DeviceError) as exc:
                self.sdo_errors += 1
                if self.sdo_errors == 1:
                    self._log.warning("sdo poll failed", field=poll.name, error=str(exc))
                continue
            if isinstance(raw, int | float):
                values[f"sdo.{poll.name}"] = raw * poll.scale if poll.scale != 1.0 else raw
        if values and self._sink is not None:
            self._sink.publish(values, time.time())

    async def command(self, segment: str, values: Mapping[str, Value]) -> Result:
        """A control (enable/disable/quick_stop/fault_reset) or a motion command, already range-checked."""
        if any(key in values for key in CONTROL_KEYS):
            return self._control(values)
        return self._motion(values)

    def _control(self, values: Mapping[str, Value]) -> Result:
        for key in CONTROL_KEYS:
            if values.get(key) is True or values.get(key) == 1:
                self._log.info("drive control", command=key)
                self._dropped(f"drive control {key}")  # every goal change starts from zero velocity
                for drive in self.drives.values():
                    if key == "fault_reset":
                        drive.fault_reset()
                    else:
                        drive.set_goal({"quick_stop": sw.Goal.QUICK_STOP, "disable": sw.Goal.DISABLED,
                                        "enable": sw.Goal.ENABLED}[key])
                if self._sink is not None:
                    self._sink.publish({"enabled": self._enabled()}, time.time())
                break
        return Result.APPLIED

    def _motion(self, values: Mapping[str, Value]) -> Result:
        """Wheel speeds to the drives: CLAMPED to the speed limit, REFUSED (and every drive set to zero, the
        safe value) when a speed cannot be represented on the wire or a drive is not enabled."""
        try:
            speeds, clamped = self._speeds(values)
        except ValueError as exc:
            self._limited.warning("motion command refused; drives set to zero", reason=str(exc))
            for drive in self.drives.values():
                drive.set_velocity(0.0)
            return Result.REFUSED
        # All or none: one drive not enabled must not leave another running its previous command (or take the
        # new one alone: a diff drive would spin) while the result says REFUSED; then every drive goes to zero.
        ready = all(d.goal is sw.Goal.ENABLED and d.state is sw.State.ENABLED for d in self.drives.values())
        if not ready and any(speed != 0.0 for speed in speeds.values()):
            for drive in self.drives.values():
                drive.set_velocity(0.0)
            return Result.REFUSED
        for role, speed in speeds.items():
            if role in self.drives:
                self.drives[role].set_velocity(speed)
        return Result.CLAMPED if clamped else Result.APPLIED

    def _speeds(self, values: Mapping[str, Value]) -> tuple[dict[str, float], bool]:
        """Per-drive speeds (rad/s) and whether the limit scaled them; ValueError if they cannot go out."""
        s = self.settings
        if s.kind != "diff_drive":
            speeds = {"drive": _number(values.get("drive.velocity"))}
        elif "left" in values or "right" in values:
            speeds = {"left": _number(values.get("left")), "right": _number(values.get("right"))}
        else:
            left, right = sw.wheel_speeds(_number(values.get("linear")), _number(values.get("angular")),
                                          s.wheel_radius, s.track_width)
            speeds = {"left": left, "right": right}
        if not all(math.isfinite(v) for v in speeds.values()):
            raise ValueError(f"wheel speeds {speeds} are not finite")
        clamped = False
        if self.speed_limit is not None:
            if s.kind == "diff_drive":
                left, right = sw.limit_pair(speeds["left"], speeds["right"], self.speed_limit)
                clamped = (left, right) != (speeds["left"], speeds["right"])
                speeds = {"left": left, "right": right}
            else:
                v = speeds["drive"]
                speeds["drive"] = max(-self.speed_limit, min(self.speed_limit, v))
                clamped = speeds["drive"] != v
        for role, speed in speeds.items():
            counts = sw.to_counts(speed, s.encoder_cpr, s.gear_ratio)
            if not -sw.INT32_MAX <= counts <= sw.INT32_MAX:  # symmetric: an inverted drive negates it
                raise ValueError(f"{role} wheel speed {speed:g} rad/s is {counts} increments/s: beyond int32")
        return speeds, clamped

    def _dropped(self, reason: str) -> None:
        if self._sink is not None:
            self._sink.outputs_dropped(reason)

    async def halt(self, reason: str) -> None:
        """Zero velocity and quick stop on every drive now."""
        self._halt(reason)

    def _halt(self, reason: str) -> None:
        self._log.warning("drive halt", reason=reason)
        self._dropped(reason)
        for drive in self.drives.values():
            drive.set_goal(sw.Goal.QUICK_STOP)
        if self._sink is not None:
            self._sink.publish({"enabled": False}, time.time())

    async def close(self) -> None:
        """Cancel reconfigurations and stop listening; the bus itself is closed by its owner."""
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        for drive in self.drives.values():
            drive.detach()
        self.net.forget(self._on_sync)
        self.net.forget(self._bus_lost)
        self._listening = False

    def status(self) -> dict[str, Any]:
        """Per-drive state and counters."""
        summary = {role: f"{d.state.value}, node {d.id}, goal {d.goal.value}, boots {d.boots}, emcy {d.emcys}, "
                         f"bad frames {d.bad_frames}{'' if d.alive else ', silent'}" for role, d in self.drives.items()}
        return {**summary, "drives": {role: d.status() for role, d in self.drives.items()},
                "incomplete_sync_cycles": self.incomplete_cycles, "sdo_errors": self.sdo_errors,
                "coalesced": self._batch.coalesced if self._batch else 0}

    # -- from the drives and the bus (on the loop) ----------------------------------------------------------

    def drive_sample(self, role: str, slot: int, values: dict[str, Value], stamp: float,
                     changed: bool = False) -> None:
        """A drive's TPDO (slot 1, 2) or fault update (slot -1): published now, or gathered per SYNC cycle.
        `changed`: the drive's state changed, so `enabled` may have too."""
        if self._sink is None:
            return
        if changed:
            values["enabled"] = enabled = self._enabled()
            if enabled != self._was_enabled:
                self._was_enabled = enabled  # enabled from zero, or out of operation: nothing sent is held
                self._dropped("drives enabled" if enabled else f"{role} drive left operation enabled")
        if self.net.config.sync is None or slot < 0:
            self._sink.publish(values, stamp or None)
            return
        self._pending.update(values)
        self._seen.add((role, slot))
        if len(self._seen) == TPDOS_PER_DRIVE * len(self.drives):
            self._sink.publish(self._pending, stamp or None)
            self._pending = {}
            self._seen.clear()

    def _on_sync(self) -> None:
        if self._seen:
            self.incomplete_cycles += 1
            self._pending = {}
            self._seen.clear()
        for drive in self.drives.values():
            drive.send()

    def drive_lost(self, role: str, reason: str) -> None:
        """A drive's heartbeat stopped: every drive quick-stops and the device is COMM_LOST."""
        self._halt(reason)
        if self._sink is not None:
            self._sink.lost(Quality.COMM_LOST, reason)

    def drive_rebooted(self, role: str) -> None:
        """A drive sent a boot-up: stop the others, reconfigure that one alone (it stays disabled)."""
        self._halt(f"{role} drive rebooted")
        if self._sink is not None:
            self._sink.publish({f"{role}.state": "booting", "enabled": False}, time.time())
        task = asyncio.get_running_loop().create_task(self._reconfigure(role))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _reconfigure(self, role: str) -> None:
        drive = self.drives[role]
        delay = self.net.config.backoff_min
        while not self._closed and not drive.booted:
            try:
                await drive.boot(reset=False)
            except (DeviceTimeout, DeviceError) as exc:
                self._log.warning("drive reconfigure failed", role=role, error=str(exc))
                await asyncio.sleep(delay)
                delay = min(delay * 2, self.net.config.backoff_max)
            except TransportError:
                return  # the bus is gone: the runtime restarts the whole device
        if self._sink is not None and drive.booted:
            self._sink.publish(self._snapshot(), time.time())

    def _bus_lost(self, error: TransportError) -> None:
        for drive in self.drives.values():
            drive.detach()
        if self._sink is not None:
            self._sink.lost(Quality.COMM_LOST, str(error))

    def _enabled(self) -> bool:
        return bool(self.drives) and all(
            d.state is sw.State.ENABLED and d.goal is sw.Goal.ENABLED for d in self.drives.values())

    def _snapshot(self) -> dict[str, Value]:
        values: dict[str, Value] = {"enabled": self._enabled()}
        for role, d in self.drives.items():
            values.update({f"{role}.state": d.state.value, f"{role}.statusword": d.statusword,
                           f"{role}.fault": d.fault_code, f"{role}.fault_text": d.fault_text})
        return values


def _number(value: Value | None) -> float:
    return float(value) if isinstance(value, int | float) else 0.0


def eds_speed_limit(od: canopen.ObjectDictionary, encoder_cpr: int, gear_ratio: float) -> float | None:
    """The drive's own speed limit as rad/s at the wheel, from its object dictionary's defaults: 0x607F (max
    profile velocity), else 0x6080 (max motor speed), both in increments/s; None if the EDS has neither."""
    for index in (0x607F, 0x6080):
        try:
            entry = od[index]
        except KeyError:
            continue
        default = getattr(entry, "default", None)
        if isinstance(default, int | float) and default > 0:
            return sw.from_counts(int(default), encoder_cpr, gear_ratio)
    return None
