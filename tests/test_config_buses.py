"""The new bus kinds in the map (Modbus RTU, RTU over TCP, UDP), serial unit ids, constant fields, and the RTU
bus-load estimate with the warnings `gatewayctl validate` gives from it.

Bad and good maps are data files under tests/maps/buses/ carrying their exact problems as `# expect: ` lines
(full text: the map is validated from its own folder, by its file name).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gatewayd import protocols
from gatewayd.codecs.modbus import ReadRequest, WriteRequest
from gatewayd.config import loads, validate
from gatewayd.config.busload import (
    DEFAULT_REPLY,
    Transaction,
    estimate,
    read_transaction,
    write_transaction,
)
from gatewayd.config.durations import parse_duration
from gatewayd.config.parse import parse_map
from gatewayd.config.profiles import shipped_shown
from gatewayd.errors import ConfigError, Problem
from gatewayd.model import (
    Config,
    Encoding,
    ModbusRtuBus,
    ModbusRtuOverTcpBus,
    ModbusTcpBus,
    ModbusUdpBus,
    Parity,
    Register,
    Rs485,
    Table,
)

MAPS = Path(__file__).parent / "maps" / "buses"
BAD = sorted((MAPS / "bad").glob("*.yaml"))
GOOD = sorted((MAPS / "good").glob("*.yaml"))
DOCS = Path(__file__).parent.parent / "docs" / "config.md"
RTU_LINE = "  rs485: {kind: modbus_rtu, device: /dev/ttyS4, baudrate: 115200, parity: N, stopbits: 1, timeout: 200ms}\n"


def expected(path: Path) -> list[str]:
    """The `# expect: ` lines of a map file; a shipped profile's path as shown from the map's folder."""
    lines = [line[len("# expect: ") :] for line in path.read_text().splitlines() if line.startswith("# expect: ")]
    return [line.replace("gatewayd/profiles/", f"{shipped_shown(path.parent)}/") for line in lines]


def shown(path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Config | None, list[str]]:
    """validate() from the map's folder, by file name; the problems as printed."""
    monkeypatch.chdir(path.parent)
    config, problems = validate(path.name)
    return config, [str(p) for p in problems]


def attempt(text: str) -> tuple[Config | None, list[Problem]]:
    """Inline map text named t.yaml: its Config (None on errors) and every problem."""
    return parse_map(text, "t.yaml")


# ---------------------------------------------------------------------------------------------------------------
# Data-file maps


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_bus_map_reports_exactly_its_expected_problems(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A bad map yields no Config and exactly its expected problems, with line:col, in file order."""
    want = expected(path)
    assert want
    config, got = shown(path, monkeypatch)
    assert config is None
    assert got == want


@pytest.mark.parametrize("path", GOOD, ids=[p.stem for p in GOOD])
def test_good_bus_map_loads_with_exactly_its_expected_warnings(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A good map loads, and its warnings are exactly the expected ones."""
    config, got = shown(path, monkeypatch)
    assert config is not None
    assert got == expected(path)


# ---------------------------------------------------------------------------------------------------------------
# The model


def test_issue_rtu_bus_form_is_accepted_as_written() -> None:
    """The issue's one-line RTU bus gives 115200 8N1, 200 ms timeout, the spec's 1.75 ms silence, auto RS-485."""
    config = loads(
        "buses:\n" + RTU_LINE + "devices:\n  io1: {bus: rs485, unit_id: 3, segments: {io_state: "
        "{direction: to_ros, fields: {di0: {type: BOOL, from: {discrete: 0}}}}}}\n"
    )
    bus = config.bus("rs485")
    assert bus == ModbusRtuBus(
        "rs485", "/dev/ttyS4", baudrate=115200, parity=Parity.NONE, stopbits=1, bytesize=8, timeout=0.2
    )
    assert isinstance(bus, ModbusRtuBus)
    assert (bus.bits_per_char, bus.frame_gap, bus.silence, bus.rs485) == (10, 0.00175, None, Rs485())
    assert (bus.backoff_min, bus.backoff_max, bus.turnaround) == (0.1, 10.0, 0.1)
    assert config.device("io1").unit_id == 3


def test_every_key_of_the_new_bus_kinds_reaches_the_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """rtu_full.yaml: every RTU, RS-485, RTU-over-TCP and UDP key, and the defaults of each kind."""
    config, _ = shown(MAPS / "good" / "rtu_full.yaml", monkeypatch)
    assert config is not None
    assert config.bus("line") == ModbusRtuBus(
        "line",
        "/dev/ttyS4",
        baudrate=9600,
        parity=Parity.ODD,
        stopbits=2,
        bytesize=8,
        timeout=0.3,
        silence=0.005,
        turnaround=0.25,
        rs485=Rs485("rts", False, 0.0002, 0.001),
        backoff_min=0.05,
        backoff_max=2.0,
    )
    assert config.bus("fast") == ModbusRtuBus(
        "fast", "/dev/ttyS5", 115200, Parity.EVEN, silence=0.001, rs485=Rs485(delay_before_tx=0.001)
    )
    assert config.bus("defaults") == ModbusRtuBus("defaults", "/dev/ttyUSB0")
    assert config.bus("gw") == ModbusRtuOverTcpBus("gw", "10.0.0.2", 4001, 2.0, 1.0, 30.0)
    assert config.bus("udp") == ModbusUdpBus("udp", "10.0.0.3")
    assert (config.device("meter").unit_id, config.device("everyone").unit_id) == (247, 0)


@pytest.mark.parametrize(
    ("written", "parity"),
    [("N", Parity.NONE), ("E", Parity.EVEN), ("O", Parity.ODD), ("n", Parity.NONE), ('"N"', Parity.NONE),
     ("none", Parity.NONE), ("even", Parity.EVEN), ("Odd", Parity.ODD)],
)  # fmt: skip
def test_parity_spellings(written: str, parity: Parity) -> None:
    """Parity is N, E or O, in either case, or the words none, even, odd."""
    config = loads(_rtu_map(f"parity: {written}"))
    bus = config.bus("line")
    assert isinstance(bus, ModbusRtuBus)
    assert bus.parity is parity


@pytest.mark.parametrize(
    ("written", "message"),
    [
        ("no", "parity no is read as the boolean false, as YAML 1.1 reads unquoted no (write N for no parity)"),
        ("false", "parity false is read as the boolean false, as YAML 1.1 reads unquoted false "
                  "(write N for no parity)"),
        ("on", "parity on is read as the boolean true, as YAML 1.1 reads unquoted on "
               "(write E for even or O for odd parity)"),
        ("2", "parity the number 2 is not one of N, E, O (N none, E even, O odd)"),
    ],
)  # fmt: skip
def test_parity_that_yaml_reads_as_a_boolean_says_so(written: str, message: str) -> None:
    """`parity: no` (YAML 1.1's boolean false) is an error at the value that says how YAML read it."""
    _, problems = attempt(_rtu_map(f"parity: {written}"))
    assert [(p.line, p.column, p.path, f"{p.message} ({p.hint})") for p in problems] == [
        (2, 73, "buses.line.parity", message)
    ]


def test_constant_field_reaches_the_model() -> None:
    """`value:` becomes Field.constant in the field's type, checked through scale against the encoding."""
    config = loads(
        "buses: {tcp: {kind: modbus_tcp, host: 127.0.0.1}}\ndevices:\n  d:\n    bus: tcp\n    segments:\n"
        "      c:\n        direction: to_device\n        fields:\n"
        "          wd: {type: UINT, to: {holding: 16}, value: 500, unit: ms}\n"
        "          gain: {type: REAL, to: {holding: 2, encoding: int16}, scale: 0.5, value: 1.5}\n"
        "          on: {type: BOOL, to: {coil: 0}, value: false}\n"
    )
    segment = config.device("d").segments[0]
    assert segment.field("wd").constant == 500
    assert segment.field("wd").target == Register(Table.HOLDING, 16, Encoding.UINT16)
    assert segment.field("gain").constant == 1.5
    assert segment.field("on").constant is False
    assert all(f.safe is None and not f.once for f in segment.fields)


def _rtu_map(bus_keys: str, polls: tuple[str, ...] = ("1s",), baud: int = 19200) -> str:
    """A map with one RTU line `line` and one device per poll period, each reading one holding register."""
    devices = "".join(
        f"  m{i}: {{bus: line, unit_id: {i + 1}, poll: {poll}, segments: {{m{i}_state: {{direction: to_ros, "
        f"fields: {{a: {{type: UINT, from: {{holding: 0}}}}}}}}}}}}\n"
        for i, poll in enumerate(polls)
    )
    bus = f"  line: {{kind: modbus_rtu, device: /dev/ttyS1, baudrate: {baud}, {bus_keys}}}\n"
    return f"buses:\n{bus}devices:\n{devices}"


# ---------------------------------------------------------------------------------------------------------------
# Bus load: frame sizes, hand-computed figures, warning thresholds


def test_frame_sizes_of_each_function() -> None:
    """Reads: 8 out, 5 + 2n (registers) or 5 + ceil(n/8) (bits) back; writes FC5/6 8+8, FC15/16 9+data and 8."""
    assert read_transaction(ReadRequest(Table.HOLDING, 0, 10)) == Transaction(8, 25)
    assert read_transaction(ReadRequest(Table.INPUT, 0, 125)) == Transaction(8, 255)
    assert read_transaction(ReadRequest(Table.COIL, 0, 20)) == Transaction(8, 8)
    assert read_transaction(ReadRequest(Table.DISCRETE, 0, 8)) == Transaction(8, 6)
    assert write_transaction(WriteRequest(Table.HOLDING, 5, (1,), single=True)) == Transaction(8, 8)
    assert write_transaction(WriteRequest(Table.COIL, 5, (1,), single=True)) == Transaction(8, 8)
    assert write_transaction(WriteRequest(Table.HOLDING, 5, (1, 2, 3, 4))) == Transaction(17, 8)
    assert write_transaction(WriteRequest(Table.COIL, 0, (1,) * 10)) == Transaction(11, 8)
    assert write_transaction(WriteRequest(Table.HOLDING, 5, (1,), single=True), broadcast=True) == Transaction(8, 0)
    assert (Transaction(8, 8).frames, Transaction(8, 0).frames) == (2, 1)


HAND_MAP = """\
buses:
  line: {kind: modbus_rtu, device: /dev/ttyS1, baudrate: 9600, parity: E}
  tcp: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  drive:
    bus: line
    unit_id: 5
    poll: 500ms
    segments:
      drive_state:
        direction: to_ros
        fields:
          regs: {type: "ARRAY[0..9] OF UINT", from: {holding: 0}}
          bits: {type: "ARRAY[0..19] OF BOOL", from: {coil: 0}}
      drive_cmd:
        direction: to_device
        fields:
          target: {type: "ARRAY[0..1] OF REAL", to: {holding: 100}}
          enable: {type: BOOL, to: {coil: 5}}
          watchdog: {type: UINT, to: {holding: 200}, value: 100}
  everyone:
    bus: line
    unit_id: 0
    poll: 1s
    segments:
      all_cmd: {direction: to_device, fields: {reset: {type: UINT, to: {holding: 7}}}}
  elsewhere:
    bus: tcp
    poll: 10ms
    segments:
      far_state: {direction: to_ros, fields: {a: {type: UINT, from: {holding: 0}}}}
"""


def test_estimate_matches_hand_computed_figures() -> None:
    """9600 8E1: reads 33 + 16 bytes, writes FC16 17+8 and FC5 8+8 (the constant not counted), each with two
    silences and 1 ms reply allowance; a broadcast FC6 of 8 bytes, one silence and the bus's 100 ms broadcast
    turnaround; devices on other buses not counted."""
    config = loads(HAND_MAP)
    bus = config.bus("line")
    assert isinstance(bus, ModbusRtuBus)
    load = estimate(bus, config.devices)
    char = 11 / 9600  # start, 8 data, even parity, stop
    gap = 3.5 * char  # 3.5 character times at 19200 baud and below
    turn = 0.001
    assert (load.bus, load.baudrate, load.bits_per_char, load.reply) == ("line", 9600, 11, DEFAULT_REPLY)
    assert load.frame_gap == pytest.approx(gap)
    drive, everyone = load.devices
    assert (drive.device, drive.poll, everyone.device, everyone.poll) == ("drive", 0.5, "everyone", 1.0)
    assert drive.reads == (Transaction(8, 8), Transaction(8, 25))  # coils first, then holding
    assert drive.writes == (Transaction(8, 8), Transaction(17, 8))  # FC5 coil 5, then FC16 holding 100..103
    assert everyone.writes == (Transaction(8, 0),)
    assert drive.read_seconds == pytest.approx((16 + 33) * char + 4 * gap + 2 * turn)
    assert drive.write_seconds == pytest.approx((16 + 25) * char + 4 * gap + 2 * turn)
    assert everyone.seconds == pytest.approx(8 * char + gap + 0.1)
    assert drive.share == pytest.approx(drive.seconds / 0.5)
    assert load.utilisation == pytest.approx(drive.seconds / 0.5 + everyone.seconds / 1.0)
    assert load.read_utilisation == pytest.approx(drive.read_seconds / 0.5)
    assert load.transactions_per_second == pytest.approx(4 / 0.5 + 1 / 1.0)


def test_silence_and_turnaround_enter_every_transaction() -> None:
    """Above 19200 baud the silence is the fixed 1.75 ms unless set; reply=0 takes 1 ms off each transaction."""
    config = loads(HAND_MAP.replace("baudrate: 9600", "baudrate: 115200"))
    bus = config.bus("line")
    assert isinstance(bus, ModbusRtuBus)
    assert bus.frame_gap == 0.00175
    with_turn, without = estimate(bus, config.devices), estimate(bus, config.devices, reply=0.0)
    assert with_turn.devices[0].seconds - without.devices[0].seconds == pytest.approx(4 * 0.001)
    slow = loads(HAND_MAP.replace("baudrate: 9600", "baudrate: 115200, silence: 5ms")).bus("line")
    assert isinstance(slow, ModbusRtuBus)
    extra = estimate(slow, config.devices).devices[0].seconds - with_turn.devices[0].seconds
    assert extra == pytest.approx(8 * (0.005 - 0.00175))  # 4 transactions, 2 frames each


# One read of one holding register at 19200 8N1: (8 + 7) bytes × 10 bits / 19200 + 2 × 3.5 characters + 1 ms.
ONE_READ = 15 * 10 / 19200 + 2 * 3.5 * 10 / 19200 + 0.001


@pytest.mark.parametrize(
    ("polls", "message"),
    [
        (("25ms",), None),
        (("1s", "1s", "1s"), None),
        (
            ("16ms",),
            "buses.line: at 19200 baud, 10 bits per character, its devices need 78% of the line when every "
            "command changes in every poll (reads alone: 78%): m0 78% (1 transaction(s) every 16ms); little room "
            "is left for retries and slow replies",
        ),
        (
            ("1s", "12ms"),
            "buses.line: at 19200 baud, 10 bits per character, its devices need 105% of the line when every "
            "command changes in every poll (reads alone: 105%): m1 104% (1 transaction(s) every 12ms), "
            "m0 1% (1 transaction(s) every 1000ms); their polls cannot all be met (poll less often, raise the baud "
            "rate or share the devices out over more lines)",
        ),
    ],
)
def test_bus_load_warning_thresholds(polls: tuple[str, ...], message: str | None) -> None:
    """Up to 70 % nothing; above it a note; above 100 % a warning naming the utilisation and every device."""
    config, problems = attempt(_rtu_map("parity: N", polls))
    assert config is not None
    bus = config.bus("line")
    assert isinstance(bus, ModbusRtuBus)
    load = estimate(bus, config.devices)
    assert load.utilisation == pytest.approx(sum(ONE_READ / parse_duration(p) for p in polls))
    got = [f"{p.path}: {p.message}" + (f" ({p.hint})" if p.hint else "") for p in problems]
    assert got == ([] if message is None else [message])
    assert all(p.warning and (p.line, p.column) == (2, 9) for p in problems)


def test_tcp_buses_get_no_bus_load_warning() -> None:
    """The estimate is for serial lines: a 1 ms poll on Modbus TCP warns only about the poll itself."""
    text = _rtu_map("parity: N", ("1ms",))
    text = text.replace("kind: modbus_rtu, device: /dev/ttyS1, baudrate: 19200, parity: N", "kind: modbus_tcp, host: h")
    config, problems = attempt(text)
    assert config is not None
    assert isinstance(config.bus("line"), ModbusTcpBus)
    assert [p.path for p in problems] == ["devices.m0.poll"]


def test_every_new_bus_key_is_documented() -> None:
    """docs/config.md names every key of the new bus kinds, RS-485 settings and constant fields."""
    from gatewayd.config import buses

    docs = DOCS.read_text()
    keys = {*buses.MODBUS_RTU_KEYS, *buses.RS485_KEYS, *buses.NETWORK_KEYS, *protocols.BUILTIN, "value"}
    keys |= {m.value for m in buses.Rs485Mode}
    missing = sorted(k for k in keys if not re.search(rf"`[^`]*\b{k}\b[^`]*`", docs))
    assert missing == []
    assert "busload" in docs and "turnaround" in docs


def test_rtu_bytesize_7_and_sub_millisecond_ioctl_delays_are_errors() -> None:
    """7 data bits (Modbus ASCII) and ioctl delays the kernel would round to 0 ms are refused, located."""
    text = (
        "buses:\n"
        "  l: {kind: modbus_rtu, device: /dev/ttyS4, bytesize: 7, rs485: {mode: ioctl, delay_before_tx: 200us}}\n"
        "devices:\n"
        "  d: {bus: l, unit_id: 2, segments: {s: {direction: to_ros, fields: {v: {type: UINT, from: {holding: 0}}}}}}\n"
    )
    with pytest.raises(ConfigError) as info:
        loads(text, "m.yaml")
    messages = [str(p) for p in info.value.problems]
    assert messages == [
        "m.yaml:2:55: buses.l.bytesize: Modbus RTU frames are 8-bit binary: bytesize must be 8 "
        "(7 data bits is Modbus ASCII, which gatewayd does not speak)",
        "m.yaml:2:96: buses.l.rs485.delay_before_tx: delay_before_tx 200us: the kernel's RS-485 ioctl takes whole "
        "milliseconds (round it to ms, or use mode rts for sub-millisecond delays)",
    ]


def test_broadcast_write_overlaps_the_same_register_of_any_unit() -> None:
    """A unit-0 (broadcast) target reaches every unit: overlapping a unit's own target is an error, located."""
    text = (
        "buses:\n"
        "  l: {kind: modbus_rtu, device: /dev/ttyS4}\n"
        "devices:\n"
        "  io: {bus: l, unit_id: 3, segments: {c: {direction: to_device,\n"
        "       fields: {o: {type: UINT, to: {holding: 5}}}}}}\n"
        "  all: {bus: l, unit_id: 0, segments: {b: {direction: to_device,\n"
        "       fields: {o: {type: UINT, to: {holding: 5}}}}}}\n"
    )
    with pytest.raises(ConfigError) as info:
        loads(text, "m.yaml")
    [problem] = info.value.problems
    assert problem.line == 7 and "unit 0 (broadcast: every unit)" in problem.message
    assert "devices.io.segments.c.fields.o" in problem.message
