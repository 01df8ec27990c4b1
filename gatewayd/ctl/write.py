"""`gatewayctl write SEGMENT FIELD=VALUE ...`: a commissioning write that advances the writer sequence.

The fields named are changed, the others keep what the segment holds, all under one hold of the semaphore.
Then the daemon's report for that writer sequence is awaited, so the technician sees APPLIED, CLAMPED,
REFUSED or DEVICE_ERROR.
"""

from __future__ import annotations

import signal
import sys
import time
from decimal import Decimal, InvalidOperation

from gatewayd.errors import ValueSyntax
from gatewayd.model import (
    Array,
    Config,
    CType,
    Direction,
    Prim,
    Result,
    Scalar,
    Segment,
    String,
    StructType,
    Time,
    Value,
)
from gatewayd.shm import client
from gatewayd.shm.layout import Layout, layout_of

EX_USAGE = 64
EX_TEMPFAIL = 75
REPORT_WAIT = 2.0

_TRUE = {"1", "true", "on", "yes"}
_FALSE = {"0", "false", "off", "no"}


def parse_value(ctype: CType, text: str) -> Value:
    """A command-line value as the field's type: BOOL true/false, ints (0x.. too), floats, strings, a,b,c arrays."""
    if isinstance(ctype, Scalar):
        return _scalar(ctype.prim, text)
    if isinstance(ctype, String):
        return text
    if isinstance(ctype, Time):
        try:
            d = Decimal(text)
        except InvalidOperation:
            raise ValueSyntax(f"{text!r} is not a time in seconds (e.g. 12.5)") from None
        secs = int(d)
        return (secs, int((d - secs) * 1_000_000_000))
    if isinstance(ctype, Array):
        parts = [p.strip() for p in text.split(",")] if text else []
        if len(parts) > ctype.count:
            raise ValueSyntax(f"{len(parts)} elements for an array of {ctype.count}")
        return tuple(parse_value(ctype.element, p) for p in parts)
    if isinstance(ctype, StructType):
        raise ValueSyntax(f"struct {ctype.name}: write its members from ROS; gatewayctl cannot parse structs")
    raise ValueSyntax(f"unsupported type {ctype!r}")


def _scalar(prim: Prim, text: str) -> Value:
    low = text.strip().lower()
    if prim is Prim.BOOL:
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueSyntax(f"{text!r} is not a BOOL (true/false, 1/0, on/off)")
    if prim.is_float:
        try:
            return float(text)
        except ValueError:
            raise ValueSyntax(f"{text!r} is not a number") from None
    if prim is Prim.CHAR and len(text) == 1 and not text.isdigit():
        return ord(text)
    try:
        value = int(text, 0)
    except ValueError:
        raise ValueSyntax(f"{text!r} is not an integer") from None
    lo, hi = prim.int_range
    if not lo <= value <= hi:
        raise ValueSyntax(f"{value} does not fit {prim.value} ({lo}..{hi})")
    return value


def parse_assignments(segment: Segment, assignments: list[str]) -> dict[str, Value]:
    """FIELD=VALUE words as typed values of the segment's fields; ValueSyntax says what is wrong."""
    values: dict[str, Value] = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep:
            raise ValueSyntax(f"{item!r}: write FIELD=VALUE")
        try:
            field = segment.field(name)
        except KeyError:
            known = ", ".join(f.name for f in segment.fields)
            raise ValueSyntax(f"{segment.name} has no field {name!r} (fields: {known})") from None
        try:
            values[name] = parse_value(field.type, text)
        except ValueSyntax as exc:
            raise ValueSyntax(f"{segment.name}.{name}: {exc}") from None
        if field.constant is not None:
            raise ValueSyntax(f"{segment.name}.{name} is a constant device setting (value: {field.constant!r} in "
                              "the map); gatewayd writes it itself and ignores the segment")
        if field.target is None:
            print(f"note: {segment.name}.{name} has no `to:`; it never reaches the device", file=sys.stderr)
    return values


def run(
    config: Config,
    segment_name: str,
    assignments: list[str],
    wait: float = REPORT_WAIT,
    hold: float | None = None,
) -> int:
    """Parse, write, advance the sequence, await the daemon's verdict; exit 0 for APPLIED/CLAMPED.

    `hold` (seconds, 0 = until interrupted) keeps re-writing and advancing the sequence, like holding a jog
    button: on a deadman-guarded segment the command stands only while it is held.
    """
    found = [s for _, s in config.segments() if s.name == segment_name]
    if not found:
        print(f"gatewayctl: no segment {segment_name!r} in {config.path}", file=sys.stderr)
        return EX_USAGE
    segment = found[0]
    if segment.direction is not Direction.TO_DEVICE:
        print(f"gatewayctl: {segment_name} is a to_ros segment; only to_device segments take commands",
              file=sys.stderr)
        return EX_USAGE
    try:
        values = parse_assignments(segment, assignments)
    except ValueSyntax as exc:
        print(f"gatewayctl: {exc}", file=sys.stderr)
        return EX_USAGE
    layout = layout_of(segment)
    before = layout.unpack(client.read(segment_name, layout).data)
    no_edge = [f.name for f in segment.fields if f.once and f.name in values and before.get(f.name) == values[f.name]]
    seq = client.write(segment_name, layout, values)
    # An advance of the writer sequence commands every level field: show the whole command, not just the change.
    now = layout.unpack(client.read(segment_name, layout).data)
    shown = ", ".join(f"{f.name}={now.get(f.name)!r}" for f in segment.fields if f.target is not None)
    print(f"{segment_name}: wrote {', '.join(values)} as writer seq {seq}; the command is now: {shown}")
    for name in no_edge:
        print(f"note: {segment_name}.{name} already held {values[name]!r}: a once field acts on a change, so this "
              f"write sent nothing for it; write {name}={_opposite(values[name])} first to make an edge",
              file=sys.stderr)
    rc = _await_report(segment_name, layout, seq, wait)
    if no_edge and rc == 0 and set(no_edge) == set(values):
        print(f"{segment_name}: nothing changed: no edge on {', '.join(no_edge)}, nothing was sent")
        rc = 1
    if hold is None:
        if segment.deadman is not None:
            print(f"note: {segment_name} has a {segment.deadman * 1000:g} ms deadman: gatewayd writes its safe "
                  "values once the sequence stops advancing; use --hold to keep the command", file=sys.stderr)
        return rc
    return _hold(segment_name, layout, values, hold, segment.deadman)


def _hold(name: str, layout: Layout, values: dict[str, Value], seconds: float, deadman: float | None) -> int:
    period = min(0.1, deadman / 4) if deadman else 0.1
    end = time.monotonic() + seconds if seconds > 0 else None
    print(f"{name}: holding (advancing the writer sequence every {period * 1000:g} ms); Ctrl-C releases",
          file=sys.stderr)
    signal.signal(signal.SIGTERM, _interrupt)  # a supervisor's TERM releases the hold like Ctrl-C does
    try:
        while end is None or time.monotonic() < end:
            time.sleep(period)  # a synchronous CLI loop, bounded by --hold or Ctrl-C; no event loop here
            client.write(name, layout, values)
    except KeyboardInterrupt:
        pass
    print(f"{name}: released; the deadman (if any) now takes over", file=sys.stderr)
    return 0


def _opposite(value: Value) -> str:
    return "false" if value in (True, 1) else "true" if value in (False, 0) else "<another value>"


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _await_report(name: str, layout: Layout, seq: int, wait: float) -> int:
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        meta = client.read(name, layout).meta
        if (meta.applied_seq - seq) & client.SEQ_MASK < 2**63 and meta.result is not Result.NONE:  # at or past seq
            print(f"{name}: gatewayd reports {meta.result.name} for seq {meta.applied_seq}")
            return 0 if meta.result in (Result.APPLIED, Result.CLAMPED) else 1
        time.sleep(0.02)  # polling the sidecar for the daemon's report, bounded by `wait`
    print(f"{name}: no report from gatewayd within {wait:g} s (is it running?)", file=sys.stderr)
    return EX_TEMPFAIL
