"""What gatewayd writes into a CiA 402 drive at boot: its PDO layouts and the ordered SDO configuration.

No IO: `configuration` is the list of (index, subindex, value) writes, which the drive then reads back. Each PDO
is switched off (COB-ID bit 31) while its parameters and mapping change, as CiA 301 requires, and switched on
last. The data types come from the drive's own EDS.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import canopen

from gatewayd.codecs import cia402 as sw
from gatewayd.codecs.pdo import Entry, Layout, entry
from gatewayd.model import CanopenBus
from gatewayd.protocols.cia402 import DriveSettings

DISABLED = 0x80000000  # PDO COB-ID bit 31: PDO not valid
TYPE_EVENT = 255  # asynchronous, device-profile specific: on change, event timer, inhibit time
TYPE_SYNC = 1  # synchronous, every SYNC

Write = tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Plan:
    """The PDO layouts, built once from the drive's object dictionary."""

    rpdo: Layout
    tpdo1: Layout
    tpdo2: Layout

    @classmethod
    def of(cls, od: canopen.ObjectDictionary) -> Plan:
        """RPDO1 controlword + target velocity; TPDO1 statusword + velocity; TPDO2 position."""

        def e(index: int) -> Entry:
            data_type = getattr(od[index], "data_type", None)
            if not isinstance(data_type, int):
                raise ValueError(f"0x{index:04X} is not a variable in the EDS")
            return entry(index, 0, data_type)

        return cls(
            Layout([e(sw.CONTROLWORD), e(sw.TARGET_VELOCITY)]),
            Layout([e(sw.STATUSWORD), e(sw.VELOCITY_ACTUAL)]),
            Layout([e(sw.POSITION_ACTUAL)]),
        )


def configuration(plan: Plan, od: canopen.ObjectDictionary, node: int, settings: DriveSettings,
                  bus: CanopenBus) -> list[Write]:
    """The boot writes of one drive, in order (docs/devices/canopen.md, "Boot and configuration")."""
    sync = bus.sync is not None
    writes: list[Write] = [
        (0x1017, 0, round(settings.heartbeat * 1000)),
        (0x1016, 1, (bus.node_id << 16) | round(settings.consumer_timeout * 1000)),
    ]
    rtype = TYPE_SYNC if sync and settings.mode == sw.CYCLIC_SYNC_VELOCITY else TYPE_EVENT
    ttype = TYPE_SYNC if sync else TYPE_EVENT
    timing = None if sync else (round(settings.inhibit * 10_000), round(settings.event_timer * 1000))
    writes += _pdo(od, 0x1400, 0x1600, 0x200 + node, plan.rpdo, rtype, None)
    writes += _pdo(od, 0x1800, 0x1A00, 0x180 + node, plan.tpdo1, ttype, timing)
    writes += _pdo(od, 0x1801, 0x1A01, 0x280 + node, plan.tpdo2, ttype, timing)
    writes += [(0x1400 + n, 1, (0x200 + 0x100 * n + node) | DISABLED) for n in range(1, 4) if 0x1400 + n in od]
    writes += [(0x1800 + n, 1, (0x180 + 0x100 * n + node) | DISABLED) for n in range(2, 4) if 0x1800 + n in od]
    writes += [(sw.MODE, 0, settings.mode), (sw.TARGET_VELOCITY, 0, 0), (sw.CONTROLWORD, 0, 0)]
    return writes


def _pdo(od: canopen.ObjectDictionary, comm: int, mapping: int, cob: int, layout: Layout, ttype: int,
         timing: tuple[int, int] | None) -> list[Write]:
    writes: list[Write] = [(comm, 1, cob | DISABLED), (comm, 2, ttype)]
    record: Any = od[comm]
    if timing is not None and 3 in record:
        writes.append((comm, 3, timing[0]))  # inhibit time, 100 us
    if timing is not None and 5 in record:
        writes.append((comm, 5, timing[1]))  # event timer, ms
    writes.append((mapping, 0, 0))
    writes += [(mapping, i + 1, word) for i, word in enumerate(layout.words)]
    writes += [(mapping, 0, len(layout.words)), (comm, 1, cob)]
    return writes


def final_values(writes: list[Write]) -> dict[tuple[int, int], int]:
    """What each object must read back after the writes (the last value written to it)."""
    final: dict[tuple[int, int], int] = {}
    for index, sub, value in writes:
        final[(index, sub)] = value
    return final
