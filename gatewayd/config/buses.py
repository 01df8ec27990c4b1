"""The `buses:` section: each entry's kind looked up in the table of kinds (gatewayd/protocols), which names the
parser of its keys; the built-in kinds' parsers are here: Modbus TCP, RTU (serial, RS-485), RTU over TCP and UDP
links, serial lines, CANopen and CAN buses, each fully checked."""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, replace

from gatewayd import protocols
from gatewayd.config.names import check_name
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    describe,
    get_bool,
    get_choice,
    get_duration,
    get_int,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import (
    Bus,
    CanBus,
    CanopenBus,
    ModbusRtuBus,
    ModbusRtuOverTcpBus,
    ModbusTcpBus,
    ModbusUdpBus,
    Parity,
    Rs485,
    SerialBus,
)

MODBUS_TCP_KEYS = ("kind", "host", "port", "timeout", "backoff")
NETWORK_KEYS = MODBUS_TCP_KEYS  # modbus_rtu_over_tcp and modbus_udp take the same keys
MODBUS_RTU_KEYS = (
    "kind",
    "device",
    "baudrate",
    "parity",
    "stopbits",
    "bytesize",
    "timeout",
    "silence",
    "turnaround",
    "rs485",
    "backoff",
)
RS485_KEYS = ("mode", "rts_active_high", "delay_before_tx", "delay_before_rx")
BACKOFF_KEYS = ("min", "max")
SERIAL_KEYS = ("kind", "device", "baudrate", "parity", "stopbits", "bytesize", "timeout", "rs485", "backoff")
CAN_KEYS = ("kind", "interface", "channel", "bitrate", "timeout", "backoff")
CANOPEN_KEYS = (*CAN_KEYS, "sync", "heartbeat", "node_id")
# python-can interfaces gatewayd is tested with; udp_multicast is refused (it sends onto the machine's network)
CAN_INTERFACES = ("socketcan", "slcan", "virtual", "pcan", "kvaser", "ixxat", "vector", "gs_usb", "serial",
                  "socketcand", "seeedstudio", "robotell", "cantact", "canalystii", "usb2can", "nican", "neovi")
CAN_BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
# Kinds whose devices sit on a serial line: unit ids 1..247, and 0 is the broadcast address.
SERIAL_KINDS = frozenset({"modbus_rtu", "modbus_rtu_over_tcp"})
MIN_BAUD, MAX_BAUD = 300, 4_000_000

_PARITY_WORDS = {"n": Parity.NONE, "none": Parity.NONE, "e": Parity.EVEN, "even": Parity.EVEN,
                 "o": Parity.ODD, "odd": Parity.ODD}  # fmt: skip


_NETWORK_CLASSES: dict[str, type[ModbusTcpBus | ModbusRtuOverTcpBus | ModbusUdpBus]] = {
    "modbus_tcp": ModbusTcpBus,
    "modbus_rtu_over_tcp": ModbusRtuOverTcpBus,
    "modbus_udp": ModbusUdpBus,
}


class Rs485Mode(enum.Enum):
    """How the transceiver's driver-enable is switched (stored in the model as its text)."""

    AUTO = "auto"
    IOCTL = "ioctl"
    RTS = "rts"


@dataclass(frozen=True, slots=True)
class Buses:
    """The valid buses, the kind of every declared bus (None when missing or unknown), and their nodes."""

    buses: tuple[Bus, ...]
    kinds: dict[str, str | None]
    nodes: dict[str, Node]


def parse_buses(report: Report, top: MapNode) -> Buses:
    """Every bus of the map; a broken bus still has its name declared, so it is not also an 'unknown bus'."""
    node = get_map(report, top, "buses", "", required=True)
    buses: list[Bus] = []
    kinds: dict[str, str | None] = {}
    nodes: dict[str, Node] = {}
    for entry in node.entries if node is not None else ():
        path = join("buses", entry.name)
        named = check_name(report, entry.key, path, "bus")
        kinds[entry.name], bus = _bus(report, entry.name, entry.value, path)
        nodes[entry.name] = entry.value
        if bus is not None and named:
            buses.append(bus)
    return Buses(tuple(buses), kinds, nodes)


def _bus(report: Report, name: str, node: Node, path: str) -> tuple[str | None, Bus | None]:
    mapping = as_map(report, node, path)
    if mapping is None:
        return None, None
    kind = get_str(report, mapping, "kind", path, required=True)
    if kind is None:
        return None, None
    at = value_of(report, mapping, "kind", path) or mapping
    try:
        found = protocols.kind(kind)
    except Exception as exc:  # a broken plugin costs its buses, with the reason, never the whole map
        report.error(at, join(path, "kind"), f"bus kind '{kind}' comes from a plugin that failed to load: {exc}")
        return None, None
    if found is None:
        known = protocols.names()
        message = f"unknown bus kind '{kind}'; known kinds: {', '.join(known)}"
        report.error(at, join(path, "kind"), message, did_you_mean(kind, known))
        return None, None
    parse: BusParser = protocols.resolve(found.parse_bus)
    return kind, parse(report, name, kind, mapping, path)


BusParser = Callable[[Report, str, str, MapNode, str], "Bus | None"]


def parse_serial(report: Report, name: str, kind: str, mapping: MapNode, path: str) -> Bus | None:
    """A plain UART carrying a device's own protocol (a BMS): 8N1 at 9600 unless told otherwise."""
    check_keys(report, mapping, path, SERIAL_KEYS)
    device = get_str(report, mapping, "device", path, required=True)
    baudrate = get_int(report, mapping, "baudrate", path, MIN_BAUD, MAX_BAUD)
    parity_ok, parity = _parity(report, mapping, path)
    stopbits = get_int(report, mapping, "stopbits", path, 1, 2)
    bytesize = get_int(report, mapping, "bytesize", path, 5, 8)
    timeout = get_duration(report, mapping, "timeout", path)
    rs485 = _rs485(report, mapping, path) if mapping.entry("rs485") is not None else None
    backoff = _backoff(report, mapping, path)
    if device is None or backoff is None or not parity_ok or (mapping.entry("rs485") is not None and rs485 is None):
        return None
    default = SerialBus(name, device)
    return SerialBus(
        name,
        device,
        baudrate=default.baudrate if baudrate is None else baudrate,
        parity=default.parity if parity is None else parity,
        stopbits=default.stopbits if stopbits is None else stopbits,
        bytesize=default.bytesize if bytesize is None else bytesize,
        timeout=timeout or default.timeout,
        rs485=rs485,
        backoff_min=backoff[0] or default.backoff_min,
        backoff_max=backoff[1] or default.backoff_max,
    )


def parse_can(report: Report, name: str, kind: str, mapping: MapNode, path: str) -> Bus | None:
    """A CAN bus through python-can: CANopen (gatewayd the NMT master) or plain frames with a DBC file."""
    check_keys(report, mapping, path, CANOPEN_KEYS if kind == "canopen" else CAN_KEYS)
    interface = get_str(report, mapping, "interface", path, required=True)
    channel = get_str(report, mapping, "channel", path, required=True)
    if interface is not None and interface not in CAN_INTERFACES:
        at = value_of(report, mapping, "interface", path) or mapping
        if interface == "udp_multicast":
            report.error(at, join(path, "interface"), "interface udp_multicast sends CAN frames as IP multicast "
                         "onto the machine's network", "use socketcan, slcan, or virtual (in one process)")
        else:
            report.error(at, join(path, "interface"), f"unknown python-can interface '{interface}'",
                         did_you_mean(interface, CAN_INTERFACES) or f"known: {', '.join(CAN_INTERFACES)}")
        interface = None
    bitrate = get_int(report, mapping, "bitrate", path, 10_000, 1_000_000)
    if bitrate is not None and bitrate not in CAN_BITRATES:
        at = value_of(report, mapping, "bitrate", path) or mapping
        report.warn(at, join(path, "bitrate"), f"bitrate {bitrate} is not one of CiA 301's standard bit rates",
                    ", ".join(str(b) for b in CAN_BITRATES))
    timeout = get_duration(report, mapping, "timeout", path)
    backoff = _backoff(report, mapping, path)
    if interface is None or channel is None or backoff is None:
        return None
    if kind == "can":
        d = CanBus(name, interface, channel)
        return CanBus(name, interface, channel, bitrate or d.bitrate, timeout or d.timeout,
                      backoff[0] or d.backoff_min, backoff[1] or d.backoff_max)
    sync = get_duration(report, mapping, "sync", path)
    heartbeat = get_duration(report, mapping, "heartbeat", path)
    node_id = get_int(report, mapping, "node_id", path, 1, 127)
    o = CanopenBus(name, interface, channel)
    return CanopenBus(name, interface, channel, bitrate or o.bitrate, sync, heartbeat or o.heartbeat,
                      o.node_id if node_id is None else node_id, timeout or o.timeout,
                      backoff[0] or o.backoff_min, backoff[1] or o.backoff_max)


def parse_network(report: Report, name: str, kind: str, mapping: MapNode, path: str) -> Bus | None:
    """A bus reached over IP: Modbus TCP, RTU framing over TCP, or Modbus UDP."""
    check_keys(report, mapping, path, NETWORK_KEYS)
    host = get_str(report, mapping, "host", path, required=True)
    port = get_int(report, mapping, "port", path, 1, 65535)
    timeout = get_duration(report, mapping, "timeout", path)
    backoff = _backoff(report, mapping, path)
    if host is None or backoff is None:
        return None
    cls = _NETWORK_CLASSES[kind]
    default = cls(name, host)
    return cls(
        name,
        host,
        default.port if port is None else port,
        timeout or default.timeout,
        backoff[0] or default.backoff_min,
        backoff[1] or default.backoff_max,
    )


def parse_rtu(report: Report, name: str, kind: str, mapping: MapNode, path: str) -> Bus | None:
    """A serial line: port, character format, timing and RS-485 direction control."""
    check_keys(report, mapping, path, MODBUS_RTU_KEYS)
    device = get_str(report, mapping, "device", path, required=True)
    baudrate = get_int(report, mapping, "baudrate", path, MIN_BAUD, MAX_BAUD)
    parity_ok, parity = _parity(report, mapping, path)
    stopbits = get_int(report, mapping, "stopbits", path, 1, 2)
    bytesize = get_int(report, mapping, "bytesize", path, 7, 8)
    if bytesize == 7:
        entry = mapping.entry("bytesize")
        if entry is not None:
            report.error(entry.value, join(path, "bytesize"), "Modbus RTU frames are 8-bit binary: bytesize must be 8",
                         "7 data bits is Modbus ASCII, which gatewayd does not speak")
        bytesize = None
    timeout = get_duration(report, mapping, "timeout", path)
    silence = get_duration(report, mapping, "silence", path)
    turnaround = get_duration(report, mapping, "turnaround", path)
    rs485 = _rs485(report, mapping, path)
    backoff = _backoff(report, mapping, path)
    if device is None or backoff is None or rs485 is None or not parity_ok:
        return None
    default = ModbusRtuBus(name, device)
    bus = ModbusRtuBus(
        name,
        device,
        baudrate=default.baudrate if baudrate is None else baudrate,
        parity=default.parity if parity is None else parity,
        stopbits=default.stopbits if stopbits is None else stopbits,
        bytesize=default.bytesize if bytesize is None else bytesize,
        timeout=timeout or default.timeout,
        silence=silence,
        turnaround=turnaround or default.turnaround,
        rs485=rs485,
        backoff_min=backoff[0] or default.backoff_min,
        backoff_max=backoff[1] or default.backoff_max,
    )
    _check_silence(report, mapping, path, bus)
    return bus


def _parity(report: Report, mapping: MapNode, path: str) -> tuple[bool, Parity | None]:
    """(False, None) when wrong (recorded), else (True, N, E or O — or none, even, odd; None when not given).

    YAML 1.1 reads an unquoted `no`, `off` or `false` as a boolean, so those get their own message.
    """
    value = value_of(report, mapping, "parity", path)
    if value is None:
        return True, None
    at = join(path, "parity")
    raw = value.value if isinstance(value, ScalarNode) else None
    if isinstance(value, ScalarNode) and isinstance(raw, bool):
        hint = "write N for no parity" if not raw else "write E for even or O for odd parity"
        boolean = str(raw).lower()
        message = f"parity {value.text} is read as the boolean {boolean}, as YAML 1.1 reads unquoted {value.text}"
        report.error(value, at, message, hint)
        return False, None
    if isinstance(raw, str) and raw.casefold() in _PARITY_WORDS:
        return True, _PARITY_WORDS[raw.casefold()]
    got = f"'{raw}'" if isinstance(raw, str) else describe(value)
    report.error(value, at, f"parity {got} is not one of N, E, O", "N none, E even, O odd")
    return False, None


def _rs485(report: Report, mapping: MapNode, path: str) -> Rs485 | None:
    """The transceiver's direction control; None when it is wrong."""
    node = get_map(report, mapping, "rs485", path)
    if node is None:
        return None if value_of(report, mapping, "rs485", path) is not None else Rs485()
    path = join(path, "rs485")
    check_keys(report, node, path, RS485_KEYS)
    mode = get_choice(report, node, "mode", path, Rs485Mode)
    active_high = get_bool(report, node, "rts_active_high", path)
    before_tx = get_duration(report, node, "delay_before_tx", path)
    before_rx = get_duration(report, node, "delay_before_rx", path)
    if mode in (None, Rs485Mode.AUTO):
        for key in ("rts_active_high", "delay_before_tx", "delay_before_rx"):
            entry = node.entry(key)
            if entry is not None:
                report.warn(entry.key, join(path, key), f"{key} has no effect in rs485 mode auto",
                            "it applies to mode ioctl or rts")  # fmt: skip
    if mode is Rs485Mode.IOCTL:
        for key, delay in (("delay_before_tx", before_tx), ("delay_before_rx", before_rx)):
            entry = node.entry(key)
            if entry is not None and delay is not None and abs(delay * 1000 - round(delay * 1000)) > 1e-9:
                report.error(entry.value, join(path, key),
                             f"{key} {delay * 1e6:g}us: the kernel's RS-485 ioctl takes whole milliseconds",
                             "round it to ms, or use mode rts for sub-millisecond delays")
    if value_of(report, node, "mode", path) is not None and mode is None:
        return None
    default = Rs485()
    return Rs485(
        (mode or Rs485Mode.AUTO).value,
        default.rts_active_high if active_high is None else active_high,
        before_tx or default.delay_before_tx,
        before_rx or default.delay_before_rx,
    )


def _check_silence(report: Report, mapping: MapNode, path: str, bus: ModbusRtuBus) -> None:
    """A silence shorter than the spec's minimum lets devices run two frames together: worth a warning."""
    node = value_of(report, mapping, "silence", path)
    if bus.silence is None or node is None:
        return
    minimum = replace(bus, silence=None).frame_gap
    if bus.silence < minimum:
        text = node.text if isinstance(node, ScalarNode) else "it"
        report.warn(
            node,
            join(path, "silence"),
            f"silence {text} is shorter than the {minimum * 1000:.3g}ms Modbus RTU asks for at {bus.baudrate} baud",
            "devices may take two frames for one; keep it unless every device on the line copes",
        )


def _backoff(report: Report, bus: MapNode, path: str) -> tuple[float | None, float | None] | None:
    """(min, max) reconnect backoff as given (None: default); None when min > max."""
    node = get_map(report, bus, "backoff", path)
    if node is None:
        return None, None
    path = join(path, "backoff")
    check_keys(report, node, path, BACKOFF_KEYS)
    lo = get_duration(report, node, "min", path)
    hi = get_duration(report, node, "max", path)
    default = ModbusTcpBus("", "")
    if (lo or default.backoff_min) > (hi or default.backoff_max):
        lo_node, hi_node = value_of(report, node, "min", path), value_of(report, node, "max", path)
        lo_text = lo_node.text if isinstance(lo_node, ScalarNode) else "100ms (the default)"
        hi_text = hi_node.text if isinstance(hi_node, ScalarNode) else "10s (the default)"
        report.error(hi_node or lo_node or node, path, f"backoff min {lo_text} is greater than max {hi_text}")
        return None
    return lo, hi
