"""The device map as typed, immutable objects: buses, devices, segments, fields and their C types.

Everything downstream of `gatewayd.config` sees only these classes: no dicts, no string keys. The module
does no IO and imports only the standard library.

Wire addressing is Modbus's zero-based protocol address (the number in the PDU), never the 1-based "register
number" or the 4xxxx notation that device manuals often use.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TypeAlias

# ---------------------------------------------------------------------------------------------------------------
# C / IEC 61131-3 types


class Prim(enum.Enum):
    """An IEC 61131-3 elementary type as ROBIN maps it to C (see docs/segments.md)."""

    BOOL = "BOOL"
    BYTE = "BYTE"
    SINT = "SINT"
    USINT = "USINT"
    INT = "INT"
    UINT = "UINT"
    DINT = "DINT"
    UDINT = "UDINT"
    LINT = "LINT"
    ULINT = "ULINT"
    REAL = "REAL"
    LREAL = "LREAL"
    CHAR = "CHAR"

    @property
    def c_type(self) -> str:
        return _PRIM_C[self][0]

    @property
    def size(self) -> int:
        return _PRIM_C[self][1]

    @property
    def struct_char(self) -> str:
        """The `struct` module format character (native size, no alignment of its own)."""
        return _PRIM_C[self][2]

    @property
    def is_float(self) -> bool:
        return self in (Prim.REAL, Prim.LREAL)

    @property
    def is_signed(self) -> bool:
        return self.c_type.startswith("int") or self.is_float

    @property
    def int_range(self) -> tuple[int, int]:
        """Inclusive range of an integer type (BOOL is 0..1); floats have none and raise ValueError."""
        if self.is_float:
            raise ValueError(f"{self.value} is not an integer type")
        if self is Prim.BOOL:
            return 0, 1
        bits = self.size * 8
        if self.is_signed:
            return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return 0, (1 << bits) - 1


_PRIM_C: dict[Prim, tuple[str, int, str]] = {
    Prim.BOOL: ("uint8_t", 1, "B"),
    Prim.BYTE: ("int8_t", 1, "b"),
    Prim.SINT: ("int8_t", 1, "b"),
    Prim.USINT: ("uint8_t", 1, "B"),
    Prim.INT: ("int16_t", 2, "h"),
    Prim.UINT: ("uint16_t", 2, "H"),
    Prim.DINT: ("int32_t", 4, "i"),
    Prim.UDINT: ("uint32_t", 4, "I"),
    Prim.LINT: ("int64_t", 8, "q"),
    Prim.ULINT: ("uint64_t", 8, "Q"),
    Prim.REAL: ("float", 4, "f"),
    Prim.LREAL: ("double", 8, "d"),
    Prim.CHAR: ("uint8_t", 1, "B"),
}


@dataclass(frozen=True, slots=True)
class Scalar:
    """One elementary value."""

    prim: Prim


@dataclass(frozen=True, slots=True)
class String:
    """IEC STRING[length]: `char[length + 1]` in C, always NUL-terminated, truncated on write."""

    length: int = 80


@dataclass(frozen=True, slots=True)
class Time:
    """ROS time/duration: `struct { uint32_t secs; uint32_t nsecs; }`."""


@dataclass(frozen=True, slots=True)
class Array:
    """IEC `ARRAY[low..high] OF element`: a fixed C array of `high - low + 1` elements."""

    element: CType
    low: int
    high: int

    @property
    def count(self) -> int:
        return self.high - self.low + 1


@dataclass(frozen=True, slots=True)
class Member:
    """A member of a named struct type; `source` addresses are relative to the field's start address."""

    name: str
    type: CType
    source: Register | None = None


@dataclass(frozen=True, slots=True)
class StructType:
    """A named struct (an IEC DUT), declared once under `types:` and used by any number of fields.

    `span` is the number of wire units (registers, or bits for bit tables) one instance occupies, so an
    array of structs reads instance i at `address + i * span`.
    """

    name: str
    members: tuple[Member, ...]
    span: int = 0


CType: TypeAlias = Scalar | String | Time | Array | StructType


def type_name(ctype: CType) -> str:
    """The map's (IEC) spelling of a type, for messages and the expanded map: `ARRAY[0..5] OF REAL`."""
    if isinstance(ctype, Scalar):
        return ctype.prim.value
    if isinstance(ctype, String):
        return f"STRING[{ctype.length}]"
    if isinstance(ctype, Time):
        return "TIME"
    if isinstance(ctype, Array):
        return f"ARRAY[{ctype.low}..{ctype.high}] OF {type_name(ctype.element)}"
    return ctype.name


# C11 and C++20 keywords: names in the map become C struct and member names (robin_bridge compiles the
# generated header as C++), so none of them may be one.
C_KEYWORDS = frozenset(
    """
    auto break case char const continue default do double else enum extern float for goto if inline int long
    register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while
    _Alignas _Alignof _Atomic _Bool _Complex _Generic _Imaginary _Noreturn _Static_assert _Thread_local
    alignas alignof and and_eq asm bitand bitor bool catch char8_t char16_t char32_t class compl concept consteval
    constexpr constinit const_cast co_await co_return co_yield decltype delete dynamic_cast explicit export false
    friend mutable namespace new noexcept not not_eq nullptr operator or or_eq private protected public
    reinterpret_cast requires static_assert static_cast template this thread_local throw true try typeid typename
    using virtual wchar_t xor xor_eq
    """.split()  # noqa: SIM905 -- a keyword list reads best as the words themselves
)


# ---------------------------------------------------------------------------------------------------------------
# Wire mapping (Modbus)


class Table(enum.Enum):
    """The four Modbus data tables."""

    COIL = "coil"
    DISCRETE = "discrete"
    INPUT = "input"
    HOLDING = "holding"

    @property
    def is_bits(self) -> bool:
        return self in (Table.COIL, Table.DISCRETE)

    @property
    def writable(self) -> bool:
        return self in (Table.COIL, Table.HOLDING)


class Encoding(enum.Enum):
    """How a value sits in 16-bit registers (BIT: one bit of a register, or a coil/discrete input)."""

    INT16 = "int16"
    UINT16 = "uint16"
    INT32 = "int32"
    UINT32 = "uint32"
    INT64 = "int64"
    UINT64 = "uint64"
    FLOAT32 = "float32"
    FLOAT64 = "float64"
    STRING = "string"
    BIT = "bit"

    @property
    def words(self) -> int:
        """Registers one value occupies (a STRING's count is the field's `count`; BIT is 1)."""
        return _ENCODING_WORDS[self]

    @property
    def is_float(self) -> bool:
        return self in (Encoding.FLOAT32, Encoding.FLOAT64)


_ENCODING_WORDS: dict[Encoding, int] = {
    Encoding.INT16: 1,
    Encoding.UINT16: 1,
    Encoding.INT32: 2,
    Encoding.UINT32: 2,
    Encoding.INT64: 4,
    Encoding.UINT64: 4,
    Encoding.FLOAT32: 2,
    Encoding.FLOAT64: 4,
    Encoding.STRING: 1,
    Encoding.BIT: 1,
}


class Order(enum.Enum):
    """Byte order within a register, or word order within a multi-register value."""

    BIG = "big"
    LITTLE = "little"


@dataclass(frozen=True, slots=True)
class Register:
    """Where one field (or struct member, relative) lives on the wire.

    `count` is the register count of a STRING (two characters per register, high byte first by default);
    `bit` selects one bit (0 = least significant) of a register for Encoding.BIT on a register table.
    Coils and discrete inputs always have Encoding.BIT and no `bit`.
    """

    table: Table
    address: int
    encoding: Encoding
    byte_order: Order = Order.BIG
    word_order: Order = Order.BIG
    count: int = 1
    bit: int | None = None


# ---------------------------------------------------------------------------------------------------------------
# Segments, devices, buses


class Direction(enum.Enum):
    """Which way a segment's data flows."""

    TO_ROS = "to_ros"
    TO_DEVICE = "to_device"


class Quality(enum.IntEnum):
    """How much a segment's content can be trusted; the code is stored in the sidecar (docs/segments.md)."""

    NOT_YET = 0
    GOOD = 1
    STALE = 2
    COMM_LOST = 3
    DEVICE_ERROR = 4


class Result(enum.IntEnum):
    """What became of the last command (writer sequence) the daemon took from a to_device segment."""

    NONE = 0
    APPLIED = 1
    CLAMPED = 2
    REFUSED = 3
    DEVICE_ERROR = 4


class OnRange(enum.Enum):
    """What a command outside `min`/`max` (or outside the wire encoding) does: clamp, or refuse the field."""

    CLAMP = "clamp"
    REFUSE = "refuse"


class WriteFc(enum.Enum):
    """Which Modbus write functions a device accepts (some accept only 15/16)."""

    AUTO = "auto"
    SINGLE = "single"
    MULTIPLE = "multiple"


# A field value in Python: bool/int/float for scalars, str for STRING, (secs, nsecs) for Time, a tuple for an
# array, a mapping for a struct.
Value: TypeAlias = bool | int | float | str | tuple["Value", ...] | Mapping[str, "Value"]


@dataclass(frozen=True, slots=True)
class Point:
    """A field's place in a non-register device: a value its driver produces or takes by name.

    `key` names it in the driver's vocabulary: a BMS protocol's decoded quantity (`voltage`, `cell_voltages`),
    a DBC signal (`Message.Signal`), a CiA 402 drive quantity (`left.velocity`), a text frame's field. `index`
    (position in a separated record) and `regex` (pattern with one group) locate it in a configurable frame.
    """

    key: str
    index: int | None = None
    regex: str | None = None


@dataclass(frozen=True, slots=True)
class Field:
    """One member of a segment's struct, with where it is read from and/or written to.

    `constant` (the map's `value:`) makes a to_device field a fixed setting of the device, such as a
    communication watchdog: written whenever outputs are restored (at startup and after every loss of contact,
    before safe values), never taken from the segment (what ROS writes there is ignored); on a to_ros field
    (built by a protocol module, not the map: a diff drive's joint names) it is a value every sample carries.
    `restores_outputs`
    (a to_ros BOOL, e.g. an I/O module's "watchdog expired" bit): when it turns true, the device dropped its
    outputs on its own, so gatewayd restores them as after a loss of contact.
    """

    name: str
    type: CType
    source: Register | None = None
    target: Register | None = None
    scale: float = 1.0
    offset: float = 0.0
    unit: str | None = None
    minimum: float | None = None
    maximum: float | None = None
    on_range: OnRange = OnRange.CLAMP
    once: bool = False
    safe: Value | None = None
    constant: Value | None = None
    restores_outputs: bool = False
    point: Point | None = None  # where a non-register device's driver reads or writes it (source/target unset)


@dataclass(frozen=True, slots=True)
class RosQos:
    """The QoS a segment's topic is published or subscribed with (ROS 2 names; ROS 1 uses depth and latching)."""

    depth: int = 1
    durability: str = "volatile"  # volatile | transient_local (latched in ROS 1)
    reliability: str = "reliable"  # reliable | best_effort


@dataclass(frozen=True, slots=True)
class RosMapping:
    """How a segment appears in ROS: topic, message type, which message field carries which segment field.

    `topic` None: the segment's name (ROBIN's rule). `type` None: a message type generated from the segment's
    struct and named after it. `fields`: (message field path such as `linear.x`, segment field); empty for a
    generated type (every field) or a `*MultiArray` (the numeric fields in declaration order).
    """

    topic: str | None = None
    type: str | None = None
    fields: tuple[tuple[str, str], ...] = ()
    qos: RosQos = RosQos()


@dataclass(frozen=True, slots=True)
class Segment:
    """One ROBIN variable: a shm object and semaphore of this name, holding one C struct of `fields`."""

    name: str
    direction: Direction
    fields: tuple[Field, ...]
    deadman: float | None = None
    stale_after: float | None = None
    ros: RosMapping | None = None
    cycle: float | None = None  # to_device on a cyclic bus (raw CAN): resend the command this often
    remote_write: bool = False  # to_device: may be written over the network (zenoh), not only on this board

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)


@dataclass(frozen=True, slots=True)
class Device:
    """A device on a bus: its unit id, poll period (seconds) and segments."""

    name: str
    bus: str
    unit_id: int
    poll: float
    segments: tuple[Segment, ...]
    write_fc: WriteFc = WriteFc.AUTO
    max_gap: int = 8
    timeout: float | None = None
    protocol: DeviceProtocol | None = None  # non-register devices: what their driver speaks (None: registers)

    def stale_after(self, segment: Segment) -> float:
        """A to_ros segment turns STALE after this many seconds without a fresh sample."""
        return segment.stale_after if segment.stale_after is not None else 3 * self.poll


@dataclass(frozen=True, slots=True)
class ModbusTcpBus:
    """A Modbus TCP server (one connection, shared by every unit id behind it)."""

    name: str
    host: str
    port: int = 502
    timeout: float = 1.0
    backoff_min: float = 0.1
    backoff_max: float = 10.0

    kind = "modbus_tcp"


class Parity(enum.Enum):
    """Serial parity: none, even, odd."""

    NONE = "N"
    EVEN = "E"
    ODD = "O"


@dataclass(frozen=True, slots=True)
class Rs485:
    """How the RS-485 transceiver's driver-enable is switched.

    `mode` "auto": the transceiver switches itself (or the UART's kernel RS-485 mode did it); "ioctl": the
    kernel's TIOCSRS485 via pyserial's rs485_mode (RTS as driver-enable, what BeagleBone UART capes use); "rts":
    gatewayd toggles RTS around each frame. Delays are in seconds.
    """

    mode: str = "auto"
    rts_active_high: bool = True
    delay_before_tx: float = 0.0
    delay_before_rx: float = 0.0


class _CharTiming:
    """What a serial line's settings say of one character on the wire (ModbusRtuBus, SerialBus)."""

    __slots__ = ()
    baudrate: int
    parity: Parity
    stopbits: int
    bytesize: int

    @property
    def bits_per_char(self) -> int:
        """Start bit, data bits, parity bit, stop bits: 10 for 8N1, 11 for 8E1 or 8N2."""
        return 1 + self.bytesize + (0 if self.parity is Parity.NONE else 1) + self.stopbits

    @property
    def char_time(self) -> float:
        """Seconds one character takes on the wire."""
        return self.bits_per_char / self.baudrate


@dataclass(frozen=True, slots=True)
class ModbusRtuBus(_CharTiming):
    """A Modbus RTU line (RS-485 or RS-232): one master (gatewayd), many unit ids, one request at a time.

    `silence` is the inter-frame gap the master keeps before each request: 3.5 character times, or the spec's
    fixed 1.75 ms above 19200 baud (None = that default; real devices sometimes need more). `turnaround` is
    how long the line stays quiet after a broadcast (unit 0) write, which no slave answers, so that every
    slave has handled it before the next request (the spec's "turnaround delay", typically 100-200 ms).
    """

    name: str
    device: str
    baudrate: int = 19200
    parity: Parity = Parity.EVEN
    stopbits: int = 1
    bytesize: int = 8
    timeout: float = 0.2
    silence: float | None = None
    turnaround: float = 0.1
    rs485: Rs485 = Rs485()
    backoff_min: float = 0.1
    backoff_max: float = 10.0

    kind = "modbus_rtu"

    @property
    def frame_gap(self) -> float:
        """The silence actually kept between frames (seconds)."""
        if self.silence is not None:
            return self.silence
        return 0.00175 if self.baudrate > 19200 else 3.5 * self.char_time


@dataclass(frozen=True, slots=True)
class ModbusRtuOverTcpBus:
    """RTU framing (CRC, no MBAP header) over a TCP socket, as cheap serial-to-Ethernet converters speak it."""

    name: str
    host: str
    port: int = 502
    timeout: float = 1.0
    backoff_min: float = 0.1
    backoff_max: float = 10.0

    kind = "modbus_rtu_over_tcp"


@dataclass(frozen=True, slots=True)
class ModbusUdpBus:
    """Modbus over UDP (MBAP framing in datagrams)."""

    name: str
    host: str
    port: int = 502
    timeout: float = 1.0
    backoff_min: float = 0.1
    backoff_max: float = 10.0

    kind = "modbus_udp"


@dataclass(frozen=True, slots=True)
class SerialBus(_CharTiming):
    """A plain UART (or USB serial adapter) carrying one device's own protocol: a BMS, a sensor that prints."""

    name: str
    device: str
    baudrate: int = 9600
    parity: Parity = Parity.NONE
    stopbits: int = 1
    bytesize: int = 8
    timeout: float = 0.5
    rs485: Rs485 | None = None
    backoff_min: float = 0.5
    backoff_max: float = 10.0

    kind = "serial"


@dataclass(frozen=True, slots=True)
class CanopenBus:
    """A CAN bus with CANopen nodes; gatewayd is the NMT master, optional SYNC producer and a heartbeat producer.

    `interface`/`channel` are python-can's (socketcan/can0 on the board, slcan for USB adapters, virtual in
    tests). `sync`: SYNC period in seconds (None: no SYNC). `heartbeat`: the gateway's own heartbeat period;
    `node_id` the id it sends it with.
    """

    name: str
    interface: str
    channel: str
    bitrate: int = 1_000_000
    sync: float | None = None
    heartbeat: float = 0.1
    node_id: int = 127
    timeout: float = 0.5
    backoff_min: float = 0.5
    backoff_max: float = 10.0

    kind = "canopen"


@dataclass(frozen=True, slots=True)
class CanBus:
    """A CAN bus of plain frames decoded with a DBC file (chargers, many BMSs)."""

    name: str
    interface: str
    channel: str
    bitrate: int = 500_000
    timeout: float = 0.5
    backoff_min: float = 0.5
    backoff_max: float = 10.0

    kind = "can"


Bus: TypeAlias = ModbusTcpBus | ModbusRtuBus | ModbusRtuOverTcpBus | ModbusUdpBus | SerialBus | CanopenBus | CanBus


@dataclass(frozen=True, slots=True)
class DeviceProtocol:
    """What a non-register device speaks and its protocol's own settings, already checked by config.

    `kind` picks the driver (`jbd`, `daly`, `frames` on a serial bus; `diff_drive`/`cia402_drive` on canopen;
    `dbc` on can; a plugin's own). `settings` is the protocol's frozen, typed settings object, defined with its
    parser in gatewayd/protocols/<protocol>.py (`BmsSettings`, `FramesSettings`, `DriveSettings`,
    `DbcSettings`); the driver takes it as it is.
    """

    kind: str
    settings: object = None


@dataclass(frozen=True, slots=True)
class ShmSettings:
    """Permissions and lock handling shared by every segment."""

    mode: int = 0o660
    group: str | None = None
    lock_timeout: float = 0.05


@dataclass(frozen=True, slots=True)
class HealthSettings:
    """The health segment (`gateway.health`): one shm segment, laid out from the map, in which the daemon writes
    every device's and bus's state and counters every `period` for the generated ROS nodes' `/diagnostics`
    (docs/ros.md). `segment` None: not published."""

    segment: str | None = "gatewayd_health"
    period: float = 1.0


@dataclass(frozen=True, slots=True)
class GatewaySettings:
    """Daemon-wide settings from the map's `gateway:` section."""

    shm: ShmSettings = ShmSettings()
    control_socket: str = "/run/gatewayd/control.sock"
    health: HealthSettings = HealthSettings()


@dataclass(frozen=True, slots=True)
class Ros2Settings:
    """How gatewayd appears to ROS 2 nodes on rmw_zenoh: domain, node name and namespace, the distro whose
    type hashes it uses, the attachment format of that rmw_zenoh release (compact 33 B or keyed), and the
    package of the generated message types (part of their type hash: it must be the one the ROS side built)."""

    domain_id: int = 0
    node: str = "gatewayd"
    namespace: str = "/"
    distro: str = "jazzy"
    attachment: str = "compact"
    package: str | None = None  # the generated message types' package (None: codegen ros2's default name)


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """The map's `zenoh:` section: off unless present. `config` is an optional zenoh JSON5 config file (TLS,
    access control) merged under these keys; `robot` names this robot in `gatewayd/<robot>/...` keys."""

    mode: str = "client"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ()
    ros2: Ros2Settings | None = Ros2Settings()
    robot: str | None = None
    config: str | None = None


@dataclass(frozen=True, slots=True)
class MetricsSettings:
    """The map's `metrics:` section: the address of the Prometheus endpoint (off unless present). `host` is an
    IP address in its normal form (IPv6 without brackets); loopback by default, where only this machine reaches
    it."""

    host: str = "127.0.0.1"
    port: int = 9102

    @property
    def listen(self) -> str:
        """HOST:PORT as the map writes it (an IPv6 host in brackets)."""
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


@dataclass(frozen=True, slots=True)
class Config:
    """A whole, validated device map."""

    path: Path
    gateway: GatewaySettings
    buses: tuple[Bus, ...]
    devices: tuple[Device, ...]
    types: tuple[StructType, ...] = ()
    zenoh: ZenohSettings | None = None
    metrics: MetricsSettings | None = None

    def bus(self, name: str) -> Bus:
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(name)

    def device(self, name: str) -> Device:
        for d in self.devices:
            if d.name == name:
                return d
        raise KeyError(name)

    def segments(self) -> tuple[tuple[Device, Segment], ...]:
        """Every segment with the device that owns it, in map order."""
        return tuple((d, s) for d in self.devices for s in d.segments)
