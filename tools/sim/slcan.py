"""The adapter end of an slcan (Lawicel ASCII) link on a pseudo-terminal, bridged to a python-can virtual bus.

python-can's `slcan` interface is the host side of a USB-CAN adapter that speaks ASCII lines over a serial
port; there is no adapter side in python-can. This module is one: the simulator's CANopen nodes sit on a
virtual bus, and every frame crosses the pty as real slcan text, so gatewayd runs its own slcan code path.

Lines end with CR. Host → adapter: `Sn` (bit rate code), `O` (open), `L` (listen only), `C` (close), `V`/`N`
(version, serial number), `tIIILDD..` (standard frame), `TIIIIIIIILDD..` (extended), `rIIIL`/`RIIIIIIIIL`
(remote). The adapter answers CR for OK and BEL for an error, and sends received frames as the same `t`/`T`
lines. A frame sent while the channel is closed is refused with BEL, as real adapters do.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from pathlib import Path

import can

from gatewayd.codecs import slcan

OK = b"\r"
ERROR = b"\a"


def encode(msg: can.Message) -> bytes:
    """The slcan line of a received frame (the adapter → host direction): gatewayd's codec."""
    return slcan.encode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame, msg.dlc)


def decode(line: bytes) -> can.Message | None:
    """The frame of a `t`/`T`/`r`/`R` line (without its CR); None for a command line; ValueError if malformed."""
    return slcan.decode(line)


class SlcanBridge:
    """A pty pair: its slave end behind the symlink `link` (gatewayd's `channel`), its master end speaking slcan.

    Frames from the host go onto `bus` (a python-can virtual bus); frames on `bus` go to the host while the
    channel is open. Runs on the asyncio loop (`add_reader` on the master fd); python-can's Notifier thread
    delivers the bus's frames, handed over with `call_soon_threadsafe`.
    """

    def __init__(self, link: Path, bus: can.BusABC) -> None:
        self.link = link
        self.bus = bus
        self.is_open = False
        self.frames_to_host = 0
        self.frames_from_host = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/NL translation: the line carries bytes as they are
        self._buffer = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._notifier: can.Notifier | None = None

    @property
    def master(self) -> int:
        """The adapter's end of the pty (a benchmark writes frames into it as the adapter would)."""
        return self._master

    def start(self) -> None:
        """Create the symlink and start bridging (call on the loop)."""
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        self.link.symlink_to(os.ttyname(self._slave))
        self._loop = asyncio.get_running_loop()
        os.set_blocking(self._master, False)
        self._loop.add_reader(self._master, self._readable)
        self._notifier = can.Notifier(self.bus, [self._from_bus], timeout=0.1, loop=self._loop)

    def _from_bus(self, msg: can.Message) -> None:
        if self.is_open and not msg.is_error_frame:
            self.frames_to_host += 1
            self._write(encode(msg))

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._master, data)

    def _readable(self) -> None:
        try:
            chunk = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        self._buffer += chunk
        while True:
            end = self._buffer.find(b"\r")
            if end < 0:
                if len(self._buffer) > 64:  # garbage without a terminator: drop it and resync
                    self._buffer.clear()
                return
            line = bytes(self._buffer[:end]).lstrip(b"\n")
            del self._buffer[: end + 1]
            self._write(self._handle(line))

    def _handle(self, line: bytes) -> bytes:
        if not line:
            return OK
        command = line[:1]
        if command in b"OL":
            self.is_open = True
            return OK
        if command == b"C":
            self.is_open = False
            return OK
        if command in b"Ss":
            return OK
        if command == b"V":
            return b"V1013\r"
        if command == b"N":
            return b"NSIM1\r"
        if command in b"F":
            return b"F00\r"
        try:
            msg = decode(line)
        except ValueError:
            return ERROR
        if msg is None or not self.is_open:
            return ERROR
        self.frames_from_host += 1
        self.bus.send(msg)
        return b"z\r" if not msg.is_extended_id else b"Z\r"

    def stop(self) -> None:
        """Stop bridging, close the pty and remove the symlink."""
        if self._notifier is not None:
            self._notifier.stop(timeout=0.5)
        if self._loop is not None:
            self._loop.remove_reader(self._master)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
