"""The SampleDrivers of devices on a serial line: JBD and Daly BMSs (polled) and `frames` devices.

A BMS driver asks its registers every `cycle()` (one exchange at a time on the line, each bounded by the
device's timeout) and publishes one consistent BatteryState-shaped set of values (keys = the field names of
`gatewayd.protocols.bms.bms_segment`) only once every reply of the poll arrived whole: never half a
poll, never half a frame. A `frames` device either prints on its own (each good record is published as it
arrives; `cycle()` only notices silence) or is asked with its `request` text every cycle.

Outcomes: no reply -> DeviceTimeout; only corrupt replies (or a reply whose content does not decode) ->
FrameError; a JBD error status -> DeviceError; the port failing -> TransportError (the line tells every
driver on it at once, so an exchange in flight fails without waiting for its timeout). Bytes from the line
go through the protocol's deframer, which never raises, whatever arrives.

Settings (`DeviceProtocol.settings`): a JBD or Daly device's `gatewayd.protocols.bms.BmsSettings`, a frames
device's `gatewayd.protocols.frames.FramesSettings`, both parsed and checked with the map.
The exchanges themselves are `gatewayd.drivers.serial_line.LineDriver`'s. About 500 lines: the three
drivers share the BMS value assembly and the record conversions, and each is short.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import structlog

from gatewayd.codecs import daly, jbd
from gatewayd.codecs.frames import (
    BinaryDeframer,
    BinaryField,
    Deframer,
    FieldSpec,
    Kind,
    Malformed,
    TextDeframer,
    decode_binary,
    decode_record,
)
from gatewayd.drivers.energy import EnergyCounter, state_path
from gatewayd.drivers.serial_line import LineDriver, SerialLine, Step
from gatewayd.errors import DeviceError, DeviceTimeout, TransportError
from gatewayd.model import Array, Device, Direction, Field, Prim, Scalar, SerialBus, String, Value
from gatewayd.protocols.bms import BmsSettings
from gatewayd.protocols.frames import BinaryRecord, FramesSettings, TextRecord
from gatewayd.types import SampleDriver, Sink

log = structlog.get_logger()

# sensor_msgs/BatteryState constants
STATUS_CHARGING, STATUS_DISCHARGING, STATUS_NOT_CHARGING, STATUS_FULL = 1, 2, 3, 4
HEALTH_GOOD, HEALTH_OVERHEAT, HEALTH_OVERVOLTAGE, HEALTH_FAILURE, HEALTH_COLD = 1, 2, 4, 5, 6
IDLE_CURRENT = 0.05  # A: below this the pack is neither charging nor discharging
_BITS = {name: 1 << i for i, name in enumerate(jbd.PROTECTION_BITS)}
_OVERVOLTAGE = _BITS["cell_overvoltage"] | _BITS["pack_overvoltage"]
_OVERHEAT = _BITS["charge_overtemperature"] | _BITS["discharge_overtemperature"]
_COLD = _BITS["charge_undertemperature"] | _BITS["discharge_undertemperature"]


def serial_line(bus: SerialBus) -> SerialLine:
    """The SampleBus of a `kind: serial` bus: its line, making JBD, Daly and frames drivers."""
    return SerialLine(bus, create_driver)


def create_driver(line: SerialLine, device: Device) -> SampleDriver:
    """The driver of `device`'s protocol on `line`."""
    kind = device.protocol.kind if device.protocol is not None else "?"
    if kind == "jbd":
        return JbdDriver(line, device)
    if kind == "daly":
        return DalyDriver(line, device)
    if kind == "frames":
        return FramesDriver(line, device)
    raise TransportError(f"no serial driver for protocol {kind!r} (jbd, daly, frames)")


# -- BMSs: one BatteryState-shaped sample per poll ---------------------------------------------------------


class Reading(NamedTuple):
    """What one poll of a BMS learned, protocol-neutral (V, A with charging positive, Ah, degC)."""

    voltage: float
    current: float
    remaining: float
    full: float
    design: float
    soc: float  # percent
    cycles: int
    protection: int  # jbd.PROTECTION_BITS
    charge_fet: bool
    discharge_fet: bool
    balance: int  # bit i: cell i + 1
    cells: tuple[float, ...]
    temperatures: tuple[float, ...]  # the NTC sensors' (neither protocol reports a temperature per cell)
    name: str = ""


class _BmsDriver(LineDriver):
    """Polls a BMS, turns its reading into the segment's values, counts energy, logs alarms on change."""

    def __init__(self, line: SerialLine, device: Device, deframer: Deframer) -> None:
        super().__init__(line, device, deframer)
        settings = bms_settings(device)
        self.cells = settings.cells
        self.temperatures = settings.temperatures
        self._overcurrent = settings.overcurrent
        self._design = settings.design_capacity
        self._technology = settings.technology_code
        self._location = settings.location or ""
        self._serial = settings.serial_number
        self.energy = EnergyCounter(state_path(device.name, settings.state_file))
        self._loaded = False
        self._protection = 0
        self._alarm = False
        self._counts: tuple[int, int] | None = None

    async def start(self, sink: Sink) -> None:
        """Listen, and load the energy state once per driver."""
        await super().start(sink)
        if not self._loaded:
            self.energy.load(time.time())
            self._loaded = True

    async def cycle(self) -> None:
        """One poll: every register asked, then one publish."""
        try:
            reading = await self.read()
        except (DeviceTimeout, TransportError):
            self.energy.gap()
            raise
        except Malformed as exc:
            raise self.undecodable(exc) from None
        if self._sink is not None:
            self._sink.publish(self.values(reading, time.monotonic(), time.time()), time.time())

    async def read(self) -> Reading:
        """Ask the BMS everything one sample needs."""
        raise NotImplementedError

    def values(self, r: Reading, mono: float, wall: float) -> dict[str, Value]:
        """The segment's values for a reading (and the energy counted up to it)."""
        self._notice(r)
        self.energy.update(r.voltage, r.current, mono, wall)
        cells = _sized(r.cells, self.cells)
        known = [(v, i) for i, v in enumerate(cells[: len(r.cells)]) if math.isfinite(v)]
        low, low_i, high, high_i = _extremes(known)
        alarm = self._overcurrent is not None and abs(r.current) > self._overcurrent
        temps = [t for t in r.temperatures if math.isfinite(t)]
        return {
            "voltage": r.voltage, "temperature": max(temps) if temps else math.nan, "current": r.current,
            "charge": r.remaining, "capacity": r.full, "design_capacity": r.design, "percentage": r.soc / 100,
            "power_supply_status": _supply_status(r), "power_supply_health": _health(r.protection),
            "power_supply_technology": self._technology, "present": True, "cell_voltage": cells,
            "cell_temperature": (math.nan,) * self.cells,  # JBD and Daly measure NTCs, not cells: unknown
            "sensor_temperature": _sized(r.temperatures, self.temperatures), "location": self._location,
            "serial_number": str(self._serial) if self._serial is not None else r.name, "cycles": r.cycles,
            "protection": r.protection, "charge_fet": r.charge_fet, "discharge_fet": r.discharge_fet,
            "cell_balancing": jbd.balance_cells(r.balance, self.cells), "cell_min": low, "cell_max": high,
            "cell_delta": high - low, "cell_min_index": low_i, "cell_max_index": high_i,
            "power": r.voltage * r.current, "overcurrent": alarm,
            "overcurrent_limit": self._overcurrent if self._overcurrent is not None else 0.0,
            "energy_today": self.energy.today, "energy_total": self.energy.total,
        }  # fmt: skip

    def _notice(self, r: Reading) -> None:
        """Log protection, over-current and cell-count changes once each, not every poll."""
        if r.protection != self._protection:
            names = jbd.protection_names(r.protection)
            if names:
                self._log.warning("bms protection", active=names)
            else:
                self._log.info("bms protection cleared")
            self._protection = r.protection
        alarm = self._overcurrent is not None and abs(r.current) > self._overcurrent
        if alarm != self._alarm:
            self._log.warning("bms over-current" if alarm else "bms over-current cleared", current=r.current,
                              limit=self._overcurrent)
            self._alarm = alarm
        counts = (len(r.cells), len(r.temperatures))
        if counts != self._counts and counts != (self.cells, self.temperatures):
            self._log.warning("bms reports other counts than the map", cells=counts[0], temperatures=counts[1],
                              map_cells=self.cells, map_temperatures=self.temperatures)
        self._counts = counts

    async def close(self) -> None:
        """Stop listening and save the energy counted."""
        await super().close()
        self.energy.close()

    def status(self) -> dict[str, Any]:
        """Counters, the active protections (by name, and as jbd.PROTECTION_BITS bits) and the energy counter."""
        return {**super().status(), "protection": jbd.protection_names(self._protection),
                "protection_bits": self._protection,
                "energy_today_wh": round(self.energy.today, 3), "energy_total_wh": round(self.energy.total, 3),
                "energy_state_file": str(self.energy.path)}


class JbdDriver(_BmsDriver):
    """A JBD (Xiaoxiang) BMS: basic info (0x03) and cell voltages (0x04) each poll, its name (0x05) at start."""

    def __init__(self, line: SerialLine, device: Device) -> None:
        super().__init__(line, device, jbd.JbdDeframer())
        self.name = ""

    async def start(self, sink: Sink) -> None:
        """Listen, then read the device's name (best effort: a BMS without one still works)."""
        await super().start(sink)
        try:
            self.name = jbd.decode_name(await self.register(jbd.DEVICE_NAME))
        except (DeviceTimeout, DeviceError) as exc:
            self._log.info("bms name not read", error=str(exc))

    @staticmethod
    def _step(register: int) -> Step:
        return Step(jbd.encode_request(register), lambda f: f[1] == register)

    def _data(self, register: int, frame: bytes) -> bytes:
        """A response's data; DeviceError for an error status."""
        response = jbd.decode_response(frame)
        if response.status != jbd.OK:
            raise DeviceError(f"{self._device.name}: register 0x{register:02x} answered error status "
                              f"0x{response.status:02x}", response.status)
        return response.data

    async def register(self, register: int) -> bytes:
        """One register's data; DeviceError for an error status."""
        return self._data(register, (await self.exchange((self._step(register),)))[0][0])

    async def read(self) -> Reading:
        """Basic info and cell voltages, asked back to back."""
        basic, cells = await self.exchange((self._step(jbd.BASIC_INFO), self._step(jbd.CELL_VOLTAGES)))
        info = jbd.decode_basic(self._data(jbd.BASIC_INFO, basic[0]))
        volts = jbd.decode_cells(self._data(jbd.CELL_VOLTAGES, cells[0]))
        design = self._design if self._design is not None else info.nominal
        return Reading(info.voltage, info.current, info.remaining, info.nominal, design, info.soc, info.cycles,
                       info.protection, info.charge_fet, info.discharge_fet, info.balance, volts,
                       info.temperatures, self.name)


class DalyDriver(_BmsDriver):
    """A Daly BMS, asked back to back every poll: SOC (voltage, current), MOS (FETs, remaining charge), cell
    voltages and failures; at most once per `SLOW_EVERY` seconds (every poll when polled slower) also the
    status (cell and sensor counts, cycles), temperatures and balance bits, which change slowly and are carried
    between. The lowest and highest cell come from the cell voltages (what 0x91 would say, one exchange fewer)."""

    SLOW_EVERY = 1.0  # seconds

    def __init__(self, line: SerialLine, device: Device) -> None:
        super().__init__(line, device, daly.DalyDeframer())
        self._status: daly.Status | None = None
        self._temps: tuple[float, ...] = ()
        self._balance = 0
        self._slow_at: float | None = None

    @staticmethod
    def _step(command: int, count: int = 1) -> Step:
        return Step(daly.encode_request(command), lambda f: f[1] == daly.BMS and f[2] == command, count)

    async def read(self) -> Reading:
        """One chained exchange; the multi-frame ones sized from the BMS's own counts (the map's if it says 0)."""
        if self._status is None:  # the counts size this poll's multi-frame replies
            self._status = daly.decode_status(self._data((await self.exchange((self._step(daly.STATUS),)))[0][0]))
        status = self._status
        n_cells = status.cells or self.cells
        n_temps = status.temperatures or self.temperatures
        now = time.monotonic()
        slow = self._slow_at is None or now - self._slow_at >= self.SLOW_EVERY - 0.001
        steps = [self._step(daly.SOC), self._step(daly.MOS), self._step(daly.CELLS, -(-n_cells // 3)),
                 self._step(daly.FAILURES)]
        if slow:
            steps += [self._step(daly.STATUS), self._step(daly.TEMPERATURES, -(-n_temps // 7)),
                      self._step(daly.BALANCE)]
        replies = [[daly.decode_frame(f).data for f in frames] for frames in await self.exchange(steps)]
        soc, mos = daly.decode_soc(replies[0][0]), daly.decode_mos(replies[1][0])
        cells = _numbered(daly.decode_cells_frame, replies[2])[:n_cells]
        failures = daly.decode_failures(replies[3][0])
        if slow:
            self._status = daly.decode_status(replies[4][0])
            self._temps = _numbered(daly.decode_temps_frame, replies[5])[:n_temps]
            self._balance = daly.decode_balance(replies[6][0])
            self._slow_at = now
        full = mos.remaining / (soc.soc / 100) if soc.soc > 0 else math.nan
        design = self._design if self._design is not None else math.nan
        return Reading(soc.voltage, soc.current, mos.remaining, full, design, soc.soc, status.cycles,
                       daly.protection_of(failures), mos.charge_fet, mos.discharge_fet, self._balance, cells,
                       self._temps)

    @staticmethod
    def _data(frame: bytes) -> bytes:
        return daly.decode_frame(frame).data


# -- frames: records of a device that prints ----------------------------------------------------------------


class FramesDriver(LineDriver):
    """A device printing text or binary records: each good record published whole; polled with `request` if
    given."""

    def __init__(self, line: SerialLine, device: Device) -> None:
        settings = device.protocol.settings if device.protocol is not None else None
        if not isinstance(settings, FramesSettings):
            raise TypeError(f"device {device.name}: a frames driver needs FramesSettings")
        record = settings.record
        text = record.format() if isinstance(record, TextRecord) else None
        deframer: Deframer = BinaryDeframer(record.format()) if isinstance(record, BinaryRecord) else \
            TextDeframer(record.format())
        super().__init__(line, device, deframer)
        self.fmt = text
        self._request = settings.request.encode("latin-1") if settings.request is not None else None
        self._specs: list[FieldSpec] = []
        self._fields: list[tuple[str, Field, list[str]]] = []  # (point key, Field, its spec keys)
        for segment in device.segments:
            for f in segment.fields if segment.direction is Direction.TO_ROS else ():
                if f.point is not None:
                    self._fields.append((f.point.key, f, self._add_specs(f) if text is not None else []))
        self._layout = _binary_layout(device)
        self.records = 0
        self.refused = 0  # records that passed framing but whose fields did not decode
        self._heard: float | None = None

    def _add_specs(self, f: Field) -> list[str]:
        point = f.point
        assert point is not None
        element = f.type.element if isinstance(f.type, Array) else f.type
        kind = Kind.TEXT if isinstance(element, String) else Kind.BOOL if element == Scalar(Prim.BOOL) else \
            Kind.NUMBER
        count = f.type.count if isinstance(f.type, Array) else 1
        keys = [f"{point.key}[{i}]" if count > 1 else point.key for i in range(count)]
        regex = re.compile(point.regex) if point.regex is not None else None
        for i, key in enumerate(keys):
            index = point.index + i if point.index is not None else None
            self._specs.append(FieldSpec(key, kind, index=index, regex=regex))
        return keys

    def _raw(self, frame: bytes) -> dict[str, list[float | int | bool | str]]:
        """Each field's raw values (one per element), by point key; Malformed when one does not decode."""
        if self.fmt is None:
            decoded = decode_binary(self._layout, frame)
            return {key: list(v) if isinstance(v, tuple) else [v] for key, v in decoded.items()}
        assert isinstance(self._deframer, TextDeframer)
        raw = decode_record(self.fmt, self._specs, self._deframer.body(frame))
        return {key: [raw[k] for k in keys] for key, _, keys in self._fields}

    async def start(self, sink: Sink) -> None:
        """Listen; a device that talks on its own is published from now on."""
        await super().start(sink)
        self._heard = time.monotonic()

    def unsolicited(self, frame: bytes) -> None:
        """A record printed by the device on its own: published at once (when it is not polled)."""
        if self._request is not None:
            super().unsolicited(frame)
            return
        try:
            self._publish(frame)
        except Malformed as exc:
            self._log.debug("record refused", error=str(exc))

    def _publish(self, frame: bytes) -> None:
        self.records += 1
        try:
            raw = self._raw(frame)
            values = {key: _field_value(f, raw[key]) for key, f, _ in self._fields}
        except Malformed:
            self.refused += 1
            raise
        self._heard = time.monotonic()
        if self._sink is not None:
            self._sink.publish(values, time.time())

    async def cycle(self) -> None:
        """Polled: ask and publish the answer. Talking alone: a miss when no good record came for too long."""
        if not self._line.up:
            raise TransportError(f"{self._line.where}: not open")
        if self._request is not None:
            frame = (await self.ask(self._request, lambda f: True))[0]
            try:
                self._publish(frame)
            except Malformed as exc:
                raise self.undecodable(exc) from None
            return
        silent = time.monotonic() - (self._heard or 0.0)
        if silent > self._device.poll + self._timeout:
            self._heard = time.monotonic()  # one miss per silent stretch of that length
            raise DeviceTimeout(f"{self._device.name}: no good record for {silent:.1f} s")

    def status(self) -> dict[str, Any]:
        """Counters, with the records refused for their content."""
        return {**super().status(), "records": self.records, "records_refused": self.refused}


# -- helpers -----------------------------------------------------------------------------------------------


def _sized(values: tuple[float, ...], n: int) -> tuple[float, ...]:
    """Exactly n values: cut, or padded with NaN (BatteryState's "unknown")."""
    return tuple(values[:n]) + (math.nan,) * (n - len(values))


def _extremes(known: list[tuple[float, int]]) -> tuple[float, int, float, int]:
    if not known:
        return math.nan, 0, math.nan, 0
    low, high = min(known), max(known)
    return low[0], low[1], high[0], high[1]


def _numbered(decode: Callable[[bytes], tuple[int, tuple[float, ...]]], datas: list[bytes]) -> tuple[float, ...]:
    """The values of multi-frame replies in frame-number order."""
    return tuple(v for _, values in sorted(decode(d) for d in datas) for v in values)


def _supply_status(r: Reading) -> int:
    if r.current > IDLE_CURRENT:
        return STATUS_CHARGING
    if r.current < -IDLE_CURRENT:
        return STATUS_DISCHARGING
    return STATUS_FULL if r.soc >= 99.5 else STATUS_NOT_CHARGING


def _health(protection: int) -> int:
    if protection & _OVERVOLTAGE:
        return HEALTH_OVERVOLTAGE
    if protection & _OVERHEAT:
        return HEALTH_OVERHEAT
    if protection & _COLD:
        return HEALTH_COLD
    return HEALTH_FAILURE if protection else HEALTH_GOOD


def _binary_layout(device: Device) -> tuple[BinaryField, ...]:
    """Where each field of a binary record lies (empty for a text record)."""
    settings = device.protocol.settings if device.protocol is not None else None
    record = settings.record if isinstance(settings, FramesSettings) else None
    return record.layout if isinstance(record, BinaryRecord) else ()


def bms_settings(device: Device) -> BmsSettings:
    """A JBD or Daly device's settings (parsed with the map)."""
    settings = device.protocol.settings if device.protocol is not None else None
    if not isinstance(settings, BmsSettings):
        raise TypeError(f"device {device.name}: a BMS driver needs BmsSettings")
    return settings


def _field_value(f: Field, raws: list[float | int | bool | str]) -> Value:
    """A field's value from its raw record values: scaled, whole numbers for integer types, range-checked."""
    element = f.type.element if isinstance(f.type, Array) else f.type
    out: list[Value] = []
    for raw in raws:
        if isinstance(raw, bool | str) or not isinstance(element, Scalar):
            out.append(raw)
            continue
        if element.prim is Prim.BOOL:
            out.append(raw != 0)
            continue
        value = raw * f.scale + f.offset
        if not element.prim.is_float:
            lo, hi = element.prim.int_range
            if not lo <= round(value) <= hi:
                raise Malformed(f"{f.name}: {value:g} does not fit {element.prim.value}")
            out.append(round(value))
        else:
            out.append(float(value))
    return tuple(out) if isinstance(f.type, Array) else out[0]

