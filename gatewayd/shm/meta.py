"""The sidecar `<name>.meta` of a segment: its byte layout, enum codes and pack/unpack (docs/segments.md).

Version 1, 128 bytes, host byte order (little-endian on every supported board), natural alignment; the same
layout as `struct gatewayd_meta` in gatewayd_meta.h:

    off size  field              owner   meaning
      0   4   magic              daemon  0x444D5747, the bytes "GWMD"
      4   2   version            daemon  1
      6   1   direction          daemon  DIRECTION_CODES
      7   1   quality            daemon  model.Quality
      8   8   layout_hash        daemon  the struct's layout hash (docs/segments.md)
     16   4   struct_size        daemon  sizeof the struct in the data object
     20   4   daemon_pid         daemon  pid of the gatewayd process
     24   8   seq                daemon  to_ros: +1 per publish; to_device: +1 per report
     32   8   update_mono_ns     daemon  CLOCK_MONOTONIC of the last seq advance
     40   8   update_wall_ns     daemon  CLOCK_REALTIME of the last seq advance (the sample's stamp)
     48   8   heartbeat_mono_ns  daemon  CLOCK_MONOTONIC of the daemon's last write to this sidecar
     56   8   applied_seq        daemon  to_device: the writer_seq the last report is about
     64   1   result             daemon  to_device: model.Result of that command
     65   1   flags              daemon  to_device: FLAG_HOLDING_SAFE (the device holds the safe values)
     66   2   (reserved, 0)
     68   4   writer_pid         writer  to_device: pid of the ROS-side writer
     72   8   writer_seq         writer  to_device: +1 per command written into the data object
     80   8   writer_wall_ns     writer  to_device: CLOCK_REALTIME when the command was written
     88  40   (reserved, 0)

Each side writes only its own byte range (daemon 0..67, writer 68..87), always holding the segment's semaphore.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from gatewayd.model import Direction, Quality, Result

MAGIC = 0x444D5747
VERSION = 1
SIZE = 128
SUFFIX = ".meta"

DIRECTION_CODES: dict[Direction, int] = {Direction.TO_ROS: 1, Direction.TO_DEVICE: 2}
_DIRECTIONS = {code: d for d, code in DIRECTION_CODES.items()}

# The daemon's part, bytes 0..67, and the ROS writer's part, bytes 68..87 (see the table above). The daemon's
# part is also split in its rarely changing head (0..23) and its tail (24..67), so a publish packs only the tail.
DAEMON = struct.Struct("=IHBBQIIQQQQQBB2x")
DAEMON_HEAD = struct.Struct("=IHBBQII")
DAEMON_TAIL = struct.Struct("=QQQQQBB2x")
# flags: the device holds the map's safe values (the deadman fired, or startup/a loss of contact wrote them and
# no command has been delivered since), not the command the data object holds. Byte 65 was reserved (zero) in
# version 1, so older readers are unaffected.
FLAG_HOLDING_SAFE = 1
WRITER_OFFSET = 68
WRITER = struct.Struct("=IQQ")
_RESERVED = SIZE - WRITER_OFFSET - WRITER.size


def name_of(segment: str) -> str:
    """The sidecar's shm name for a segment name."""
    return segment + SUFFIX


@dataclass(frozen=True, slots=True)
class Meta:
    """A whole sidecar, decoded. `direction` is None when the code is unknown (not a valid sidecar)."""

    layout_hash: int
    struct_size: int
    direction: Direction | None
    quality: Quality = Quality.NOT_YET
    daemon_pid: int = 0
    seq: int = 0
    update_mono_ns: int = 0
    update_wall_ns: int = 0
    heartbeat_mono_ns: int = 0
    applied_seq: int = 0
    result: Result = Result.NONE
    flags: int = 0
    writer_pid: int = 0
    writer_seq: int = 0
    writer_wall_ns: int = 0
    magic: int = MAGIC
    version: int = VERSION

    @property
    def holding_safe(self) -> bool:
        """to_device: the device holds the safe values, not the command in the data object."""
        return bool(self.flags & FLAG_HOLDING_SAFE)

    @property
    def valid(self) -> bool:
        """Written by a gatewayd that speaks this version."""
        return self.magic == MAGIC and self.version == VERSION and self.direction is not None


def pack_daemon(meta: Meta) -> bytes:
    """The daemon's byte range (offset 0)."""
    return DAEMON.pack(
        meta.magic,
        meta.version,
        DIRECTION_CODES[meta.direction] if meta.direction is not None else 0,
        meta.quality,
        meta.layout_hash,
        meta.struct_size,
        meta.daemon_pid,
        meta.seq,
        meta.update_mono_ns,
        meta.update_wall_ns,
        meta.heartbeat_mono_ns,
        meta.applied_seq,
        meta.result,
        meta.flags,
    )


def pack_head(direction: Direction, quality: Quality, layout_hash: int, struct_size: int, pid: int) -> bytes:
    """Bytes 0..23 of the daemon's part."""
    return DAEMON_HEAD.pack(MAGIC, VERSION, DIRECTION_CODES[direction], quality, layout_hash, struct_size, pid)


def pack_writer(pid: int, seq: int, wall_ns: int) -> bytes:
    """The ROS writer's byte range (offset WRITER_OFFSET)."""
    return WRITER.pack(pid, seq, wall_ns)


def pack(meta: Meta) -> bytes:
    """The whole sidecar, reserved bytes zero."""
    return pack_daemon(meta) + pack_writer(meta.writer_pid, meta.writer_seq, meta.writer_wall_ns) + bytes(_RESERVED)


def unpack(data: bytes) -> Meta:
    """Decode a sidecar. Raises ValueError if it is shorter than SIZE; check `valid` before trusting it."""
    if len(data) < SIZE:
        raise ValueError(f"a sidecar has {SIZE} bytes, got {len(data)}")
    (magic, version, direction, quality, layout_hash, struct_size, pid, seq, mono, wall, beat, applied, result,
     flags) = DAEMON.unpack_from(data, 0)
    writer_pid, writer_seq, writer_wall = WRITER.unpack_from(data, WRITER_OFFSET)
    known = magic == MAGIC and version == VERSION
    return Meta(
        layout_hash=layout_hash,
        struct_size=struct_size,
        direction=_DIRECTIONS.get(direction) if known else None,
        quality=Quality(quality) if known and quality in Quality._value2member_map_ else Quality.NOT_YET,
        daemon_pid=pid,
        seq=seq,
        update_mono_ns=mono,
        update_wall_ns=wall,
        heartbeat_mono_ns=beat,
        applied_seq=applied,
        result=Result(result) if known and result in Result._value2member_map_ else Result.NONE,
        flags=flags if known else 0,
        writer_pid=writer_pid,
        writer_seq=writer_seq,
        writer_wall_ns=writer_wall,
        magic=magic,
        version=version,
    )
