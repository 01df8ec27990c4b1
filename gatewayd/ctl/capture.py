"""`gatewayctl capture BUS --seconds N -o FILE`: a bus's traffic from the running daemon, written here.

The daemon taps the frames where they already pass and streams them over the control socket
(`gatewayd/runtime/capture.py`); this side frames the bytes and writes the file (docs/capture.md):

- a CAN bus (`can`, `canopen`) with python-can's own writers, by the suffix of FILE: `.asc` (`can.ASCWriter`,
  Vector ASC) or `.log` (`can.CanutilsLogWriter`, candump -L); both are read back by `can.LogReader` and
  played by `can.player` / can-utils' canplayer;
- a Modbus or UART bus as a hex log, one line per frame: time, direction, check, bytes (`HexLog`). Received
  bytes are put back into frames here: MBAP by its length field (TCP) or one per datagram (UDP); RTU and UART
  frames as the bytes between two requests (split at a silence), checked with the protocol's CRC or checksum,
  a corrupt RTU reply told apart from the garbage around it by the reply the request asks for.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

import can

from gatewayd.codecs.daly import DalyDeframer
from gatewayd.codecs.frames import Deframer
from gatewayd.codecs.jbd import JbdDeframer
from gatewayd.codecs.rtu_frame import crc_ok, reply_length, scan_reply
from gatewayd.ctl.control_client import ReplyStream, open_stream

EX_USAGE = 64
EX_UNAVAILABLE = 69
SLACK = 5.0  # seconds past the asked ones before a silent daemon is given up on
MIN_SILENCE = 0.02  # seconds of quiet that end a received frame at the least (wake-up jitter must not split one)
MBAP_HEADER = 7
CAN_SUFFIXES = (".asc", ".log")
COUNTS_WIDTH = 120  # the header's counts line, rewritten in place at the end


@dataclass(frozen=True, slots=True)
class Frame:
    """One line of a hex log: when, which way, what the check found, the bytes."""

    stamp: float
    direction: str  # tx: gatewayd sent it; rx: gatewayd received it
    check: str  # crc-ok, crc-bad, sum-ok, sum-bad, short, junk, bad-mbap, or - (nothing to check)
    data: bytes

    def line(self) -> str:
        """The log line: `time direction check bytes`."""
        return f"{self.stamp:.6f} {self.direction} {self.check} {self.data.hex(' ')}"


class MbapFramer:
    """MBAP frames: every send is one; the TCP stream's bytes are cut at each header's length (UDP: one frame
    per datagram). The transaction id is the first two bytes of every frame."""

    def __init__(self, stream: bool) -> None:
        self._stream = stream
        self._buffer = bytearray()
        self._since = 0.0  # when the first byte of the buffer came

    def feed(self, stamp: float, direction: str, data: bytes) -> list[Frame]:
        if direction == "tx" or not self._stream:
            return [Frame(stamp, direction, "-", data)]
        if not self._buffer:
            self._since = stamp
        self._buffer += data
        out: list[Frame] = []
        while len(self._buffer) >= MBAP_HEADER:
            length = int.from_bytes(self._buffer[4:6], "big")
            if self._buffer[2:4] != b"\0\0" or not 2 <= length <= 254:  # not MBAP: the daemon reconnected
                out.append(Frame(self._since, "rx", "bad-mbap", bytes(self._buffer)))
                self._buffer.clear()
                break
            if len(self._buffer) < 6 + length:
                break
            out.append(Frame(self._since, "rx", "-", bytes(self._buffer[: 6 + length])))
            del self._buffer[: 6 + length]
            self._since = stamp
        return out

    def finish(self) -> list[Frame]:
        """What is left at the end: an incomplete frame."""
        rest, self._buffer = bytes(self._buffer), bytearray()
        return [Frame(self._since, "rx", "short", rest)] if rest else []


Checker = Callable[[bytes, bytes | None], list[tuple[str, bytes]]]
"""(received bytes, the request before them) -> the (check, bytes) parts they hold."""


def check_rtu(data: bytes, request: bytes | None) -> list[tuple[str, bytes]]:
    """An RTU frame's CRC verdict; a corrupt buffer holding the reply `request` asks for is cut around it."""
    if crc_ok(data):
        return [("crc-ok", data)]
    if request is not None and len(request) >= 4:
        with contextlib.suppress(ValueError):
            scan = scan_reply(data, request[0], request[1], reply_length(request[1:-2]))
            if scan.adu is not None:
                end = scan.skipped + len(scan.adu)
                parts = [("junk", data[: scan.skipped]), ("crc-ok", scan.adu), ("crc-bad", data[end:])]
                return [(check, part) for check, part in parts if part]
    return [("crc-bad", data)]


def deframer_check(make: Callable[[], Deframer]) -> Checker:
    """A UART protocol's verdict from its own deframer: each good frame on its line, else the whole buffer with
    sum-bad (a candidate failed its checksum or end byte), short (incomplete) or junk (no frame start)."""

    def check(data: bytes, request: bytes | None) -> list[tuple[str, bytes]]:
        deframer = make()
        frames = deframer.feed(data)
        if frames and not deframer.bad and not deframer.junk and not deframer.pending:
            return [("sum-ok", frame) for frame in frames]
        if deframer.bad:
            return [("sum-bad", data)]
        return [("short" if deframer.pending else "junk", data)]

    return check


def unchecked(data: bytes, request: bytes | None) -> list[tuple[str, bytes]]:
    """No check known (a `frames` device): the bytes as they came."""
    return [("-", data)]


CHECKS: dict[str, Checker] = {"rtu": check_rtu, "jbd": deframer_check(JbdDeframer),
                              "daly": deframer_check(DalyDeframer), "raw": unchecked}


class LineFramer:
    """Frames of a master/slave line (RTU, UART): every send is one, and the bytes received after it until the
    next send, or a silence, are one (checked by `check`)."""

    def __init__(self, check: Checker, char_time: float, silence: float) -> None:
        self._check = check
        self._char_time = char_time
        self._silence = max(silence, MIN_SILENCE)
        self._buffer = bytearray()
        self._since = 0.0
        self._last = 0.0  # when the last piece came
        self._request: bytes | None = None

    def feed(self, stamp: float, direction: str, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        if direction == "tx":
            out += self.finish()
            self._request = data
            out += [Frame(stamp, "tx", check, part) for check, part in self._check(data, None)]
            return out
        if self._buffer and stamp - self._last - len(data) * self._char_time > self._silence:
            out += self.finish()
        if not self._buffer:
            self._since = stamp
        self._buffer += data
        self._last = stamp
        return out

    def finish(self) -> list[Frame]:
        """The bytes received since the last send, as their frames."""
        if not self._buffer:
            return []
        data, self._buffer = bytes(self._buffer), bytearray()
        return [Frame(self._since, "rx", check, part) for check, part in self._check(data, self._request)]


def framer_for(ack: dict[str, Any]) -> MbapFramer | LineFramer:
    """The framer of a capture's bytes, from the daemon's acknowledgement."""
    kind = ack.get("framing")
    if kind in ("mbap", "mbap_udp"):
        return MbapFramer(stream=kind == "mbap")
    char_time = float(ack.get("char_time", 0.0))
    silence = float(ack.get("gap", 3.5 * char_time))
    return LineFramer(CHECKS.get(str(kind), unchecked), char_time, silence)


class HexLog:
    """The hex log of a Modbus or UART capture: a header, one line per frame, the counts rewritten at the end."""

    def __init__(self, path: Path, ack: dict[str, Any]) -> None:
        self._file: TextIO = path.open("w", encoding="ascii")
        self._framer = framer_for(ack)
        self.frames = 0
        started = datetime.fromtimestamp(float(ack["started"]), UTC).isoformat()
        self._file.write(f"# gatewayd capture of bus {ack['bus']} ({ack['kind']}, framing {ack['framing']}), "
                         f"{ack['seconds']:g} s asked, started {started}\n")
        self._file.write("# columns: unix time (s), tx (gatewayd sent) or rx (received), check, bytes (hex)\n")
        self._counts = self._file.tell()
        self._file.write(_counts_line(0, 0, "running"))

    def add(self, record: Sequence[Any]) -> None:
        stamp, direction, data = float(record[0]), str(record[1]), bytes.fromhex(record[2])
        self._write(self._framer.feed(stamp, direction, data))

    def _write(self, frames: list[Frame]) -> None:
        for frame in frames:
            self._file.write(frame.line() + "\n")
        self.frames += len(frames)

    def finish(self, dropped: int, reason: str) -> None:
        self._write(self._framer.finish())
        self._file.seek(self._counts)
        self._file.write(_counts_line(self.frames, dropped, reason))
        self._file.close()


def _counts_line(frames: int, dropped: int, reason: str) -> str:
    text = f"# frames {frames:>9} dropped {dropped:>9} ended: {reason}"  # dropped: what the daemon could not queue
    return f"{text[:COUNTS_WIDTH]:<{COUNTS_WIDTH}}\n"


class CanLog:
    """A CAN capture through python-can's writer for the file's suffix (.asc or .log)."""

    def __init__(self, path: Path, ack: dict[str, Any]) -> None:
        self._bus = str(ack["bus"])
        self._asc = path.suffix.lower() == ".asc"
        self._writer: can.ASCWriter | can.CanutilsLogWriter
        if self._asc:
            self._writer = can.ASCWriter(path)
            started = datetime.fromtimestamp(float(ack["started"]), UTC).isoformat()
            self._writer.file.write(f"// gatewayd capture of bus {self._bus} ({ack['kind']}), "
                                    f"{ack['seconds']:g} s asked, started {started}\n")
            self._counts = self._writer.file.tell()
            self._writer.file.write("// " + _counts_line(0, 0, "running")[2:])
        else:
            self._writer = can.CanutilsLogWriter(path, channel=self._bus)
        self.frames = 0

    def add(self, record: Sequence[Any]) -> None:
        stamp, direction, can_id, flags, dlc, data = record
        msg = can.Message(timestamp=float(stamp), arbitration_id=int(can_id), is_extended_id=bool(flags & 1),
                          is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4), dlc=int(dlc),
                          data=bytes.fromhex(data), is_rx=direction == "rx", check=False)
        self._writer.on_message_received(msg)
        self.frames += 1

    def finish(self, dropped: int, reason: str) -> None:
        if self._asc:
            file = self._writer.file
            file.seek(self._counts)
            file.write("// " + _counts_line(self.frames, dropped, reason)[2:])
            file.seek(0, 2)
        self._writer.stop()


async def capture(socket: str, bus: str, seconds: float, output: Path, out: TextIO | None = None,
                  err: TextIO | None = None) -> int:
    """Run one capture: ask the daemon, write `output` as the frames come, report the counts (to `out`, problems
    to `err`: stdout and stderr by default); the exit status."""
    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    try:
        ack, stream = await open_stream(socket, "capture", bus=bus, seconds=seconds)
    except (OSError, TimeoutError) as exc:
        print(f"gatewayctl: no answer on {socket}: {exc} (is gatewayd running? `gatewayctl dump` works without it)",
              file=err)
        return EX_UNAVAILABLE
    try:
        return await _run(ack, stream, output, out, err)
    finally:
        stream.close()


async def _run(ack: dict[str, Any], stream: ReplyStream, output: Path, out: TextIO, err: TextIO) -> int:
    if not ack.get("ok"):
        print(f"gatewayctl: capture: {ack.get('error', ack)}", file=err)
        return EX_UNAVAILABLE if ack.get("code") == "busy" else EX_USAGE
    info: dict[str, Any] = ack["capture"]
    is_can = info["framing"] == "can"
    if is_can and output.suffix.lower() not in CAN_SUFFIXES:
        print(f"gatewayctl: capture: bus {info['bus']} is a CAN bus ({info['kind']}): name the output .asc (Vector "
              f"ASC) or .log (candump -L), not {output.name!r}", file=err)
        return EX_USAGE
    try:
        log: HexLog | CanLog = CanLog(output, info) if is_can else HexLog(output, info)
    except (OSError, ValueError) as exc:
        print(f"gatewayctl: capture: cannot write {output}: {exc}", file=err)
        return 1
    loop = asyncio.get_running_loop()
    deadline = loop.time() + float(info["seconds"]) + SLACK

    def interrupted() -> None:
        nonlocal deadline
        stream.stop()
        deadline = min(deadline, loop.time() + SLACK)

    main = threading.current_thread() is threading.main_thread()  # signal handlers only there (tests use threads)
    if main:
        loop.add_signal_handler(signal.SIGINT, interrupted)
    end: dict[str, Any] | None = None
    try:
        while end is None:
            try:
                async with asyncio.timeout_at(deadline):
                    line = await stream.next()
            except (OSError, ValueError, TimeoutError) as exc:
                line = {"end": f"the daemon's stream failed ({type(exc).__name__}: {exc})", "lost": True}
            if line is None:
                line = {"end": "the daemon closed the connection", "lost": True}
            if "end" in line:
                end = line
                break
            for record in line.get("f", ()):
                log.add(record)
    finally:
        if main:
            loop.remove_signal_handler(signal.SIGINT)
        dropped = int(end.get("dropped", 0)) if end is not None else 0
        log.finish(dropped, str(end["end"]) if end is not None else "interrupted")
    reason = str(end["end"])
    print(f"captured {log.frames} frame(s) of bus {info['bus']} into {output} ({dropped} dropped; ended: {reason})",
          file=out)
    if dropped:
        print(f"gatewayctl: capture: the daemon dropped {dropped} frame(s): this side did not keep up", file=err)
    return 1 if end.get("lost") or reason in ("the daemon stops", "the bus was replaced by a reload") else 0
