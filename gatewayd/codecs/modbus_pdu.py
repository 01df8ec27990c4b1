"""Modbus PDUs on the master's side: request PDUs built from read/write requests, replies checked and unpacked.

The PDU is the transport-independent part of a Modbus message (function code and data); RTU wraps it with a
unit byte and a CRC (`gatewayd.codecs.rtu_frame`), Modbus TCP/UDP with an MBAP header. Layouts (Modbus
Application Protocol v1.1b3, section 6), all numbers big-endian:

    read  (FC 1, 2, 3, 4)  request: fc, address(2), count(2)     reply: fc, byte count, data
    write coil (FC 5)      request: fc, address(2), FF00|0000    reply: the request echoed
    write register (FC 6)  request: fc, address(2), value(2)     reply: the request echoed
    write coils (FC 15)    request: fc, address(2), count(2), byte count, bits (LSB first)
    write registers (FC 16)request: fc, address(2), count(2), byte count, registers
                           reply (15, 16): fc, address(2), count(2)
    exception              reply: fc | 0x80, exception code

Pure functions, no IO.
"""

from __future__ import annotations

import functools
import struct

from gatewayd.codecs.modbus import (
    MAX_READ_BITS,
    MAX_READ_REGISTERS,
    MAX_WRITE_BITS,
    MAX_WRITE_REGISTERS,
    ReadRequest,
    WriteRequest,
)
from gatewayd.model import Table

__all__ = [
    "READ_FUNCTION",
    "BadReply",
    "check_write",
    "describe_exception",
    "exception_code",
    "read_pdu",
    "read_values",
    "write_function",
    "write_pdu",
]

READ_FUNCTION: dict[Table, int] = {Table.COIL: 1, Table.DISCRETE: 2, Table.HOLDING: 3, Table.INPUT: 4}

_EXCEPTIONS = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


class BadReply(ValueError):
    """A well-framed reply that does not answer the request: wrong function, byte count or echo."""


def describe_exception(code: int) -> str:
    """`2 (illegal data address)`: an exception code with the spec's name, for messages."""
    name = _EXCEPTIONS.get(code)
    return f"{code} ({name})" if name else str(code)


def _address(address: int) -> bytes:
    if not 0 <= address <= 0xFFFF:
        raise ValueError(f"address {address} is outside 0..65535")
    return address.to_bytes(2, "big")


def read_pdu(request: ReadRequest) -> bytes:
    """The PDU of one read: function by table, address, count (within the protocol's limits)."""
    limit = MAX_READ_BITS if request.table.is_bits else MAX_READ_REGISTERS
    if not 1 <= request.count <= limit:
        raise ValueError(f"a read of the {request.table.value} table covers 1..{limit}, not {request.count}")
    head = bytes((READ_FUNCTION[request.table],)) + _address(request.address)
    return head + request.count.to_bytes(2, "big")


def write_function(request: WriteRequest) -> int:
    """The function code of a write: 5/6 for a single coil/register, 15/16 for several."""
    if not request.table.writable:
        raise ValueError(f"the {request.table.value} table is read-only")
    if request.table is Table.COIL:
        return 5 if request.single else 15
    return 6 if request.single else 16


def write_pdu(request: WriteRequest) -> bytes:
    """The PDU of one write; bits are 0/1, registers 0..65535."""
    function = write_function(request)
    values = request.values
    bits = request.table is Table.COIL
    for v in values:
        if not (0 <= v <= 1 if bits else 0 <= v <= 0xFFFF):
            raise ValueError(f"{v} is not a {'bit (0/1)' if bits else 'register value (0..65535)'}")
    head = bytes((function,)) + _address(request.address)
    if request.single:
        if len(values) != 1:
            raise ValueError(f"a single write carries one value, not {len(values)}")
        word = (0xFF00 if values[0] else 0x0000) if bits else values[0]
        return head + word.to_bytes(2, "big")
    limit = MAX_WRITE_BITS if bits else MAX_WRITE_REGISTERS
    if not 1 <= len(values) <= limit:
        raise ValueError(f"a write of the {request.table.value} table covers 1..{limit}, not {len(values)}")
    data = _pack_bits(values) if bits else b"".join(v.to_bytes(2, "big") for v in values)
    return head + len(values).to_bytes(2, "big") + bytes((len(data),)) + data


def _pack_bits(values: tuple[int, ...]) -> bytes:
    # Coil n of the request is bit (n % 8) of byte n // 8, least significant bit first.
    out = bytearray((len(values) + 7) // 8)
    for i, v in enumerate(values):
        if v:
            out[i // 8] |= 1 << (i % 8)
    return bytes(out)


def exception_code(reply: bytes, function: int) -> int | None:
    """The exception code if `reply` is the exception answer to `function`, else None."""
    if len(reply) >= 2 and reply[0] == function | 0x80:
        return reply[1]
    return None


def read_values(request: ReadRequest, reply: bytes) -> tuple[int, ...]:
    """The words (FC 3, 4) or bits as 0/1 (FC 1, 2) a read reply carries; BadReply if it does not fit."""
    function = READ_FUNCTION[request.table]
    if not reply or reply[0] != function:
        raise BadReply(f"function {reply[0] if reply else None} in the reply, not {function}")
    size = (request.count + 7) // 8 if request.table.is_bits else 2 * request.count
    if len(reply) < 2 or reply[1] != size or len(reply) != 2 + size:
        raise BadReply(f"{len(reply) - 2} data bytes (byte count {reply[1] if len(reply) > 1 else None}), not {size}")
    if request.table.is_bits:
        data = reply[2:]
        return tuple((data[i // 8] >> (i % 8)) & 1 for i in range(request.count))
    return _words(request.count).unpack_from(reply, 2)


@functools.lru_cache(maxsize=256)
def _words(count: int) -> struct.Struct:
    """Big-endian unsigned 16-bit words, `count` of them: one struct call per reply instead of one per word."""
    return struct.Struct(f">{count}H")


def check_write(request_pdu: bytes, reply: bytes) -> None:
    """Check a write's acknowledgement: the request echoed (FC 5, 6) or its address and count (FC 15, 16)."""
    echo = request_pdu if request_pdu[0] in (5, 6) else request_pdu[:5]
    if reply != echo:
        raise BadReply(f"acknowledgement {reply.hex(' ')}, expected {echo.hex(' ')}")
