"""Making a bus's driver: the class its kind names in the table of kinds (gatewayd/protocols, which other
packages extend through entry points), imported only when a map names that kind.

A register kind's class is a `RegisterDriver` (gatewayd.types), any other's a `SampleBus`; either takes the
bus's typed config as its only constructor argument and does no IO until it is connected or opened.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

from gatewayd import protocols

if TYPE_CHECKING:
    from gatewayd.model import Bus
    from gatewayd.types import RegisterDriver, SampleBus


def kinds() -> tuple[str, ...]:
    """Every bus kind with a driver: built-in ones first, then entry points', sorted."""
    return protocols.names()


def _kind(bus: Bus, registers: bool) -> protocols.BusKind:
    found = protocols.kind(bus.kind)
    if found is None or found.registers is not registers:
        what = "register driver" if registers else "sample bus"
        choices = ", ".join(k for k in protocols.names() if protocols.registers(k) is registers)
        raise LookupError(f"no {what} for bus kind {bus.kind!r} (available: {choices})")
    return found


def create(bus: Bus) -> RegisterDriver:
    """A new, unconnected register driver for this bus, of the class its kind names."""
    return cast("RegisterDriver", protocols.resolve(_kind(bus, True).driver)(bus))


def create_sample_bus(bus: Bus) -> SampleBus:
    """A new, unopened SampleBus for a bus of non-register devices (serial, canopen, can, a plugin's)."""
    return cast("SampleBus", protocols.resolve(_kind(bus, False).driver)(bus))
