"""A laser scanner wired to an 8 DI / 8 DO module: the module's outputs select its field set, its inputs report it.

The wiring the `safety_zone_selector` profile assumes (docs/devices/safety_zone_selector.md):

    DO0..DO2 -> scanner field-set inputs   the field-set code, binary (0..7); 0 selects the largest field
    DI0 <- protective field clear           nothing inside the active protective field
    DI1 <- warning field clear              nothing inside the active warning field
    DI2 <- scanner ok                       the scanner runs and the requested code names a configured set

The profile writes the code into the module's output register (holding 0) and reads the output image back
(input 2) as `requested_field`. A code the scanner has no field set for is a fault, as on real scanners
(which go to their safe state): scanner ok drops and both fields read not clear. The module's watchdog drops
every output, and so requests code 0, the largest field, when the master goes quiet.

This models only what the gateway sees. A real scanner's field switching is monitored by the safety
controller, which is what keeps people safe; gatewayd only requests a field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tools.sim.io8 import TICK, Io8Model, Io8Sim

CODE_MASK = 0b111  # DO0..DO2
PROTECTIVE_CLEAR, WARNING_CLEAR, SCANNER_OK = 0, 1, 2  # input channels


@dataclass(frozen=True, slots=True)
class FieldSet:
    """How far the scanner's protective and warning fields reach (metres, in the direction of travel)."""

    protective: float
    warning: float


# Code 0 is the largest field (what the module's outputs at 0 select); higher codes are smaller fields for
# slow work near a station, the smallest (3) for docking.
DEFAULT_FIELDS: dict[int, FieldSet] = {
    0: FieldSet(2.0, 3.0),
    1: FieldSet(1.2, 2.0),
    2: FieldSet(0.6, 1.0),
    3: FieldSet(0.3, 0.5),
}


@dataclass
class ZoneModel(Io8Model):
    """The module plus the scanner on its outputs and inputs; `obstacle` is the distance of the nearest object
    in front of the scanner (None: nothing in range), `fault` a scanner that has failed."""

    fields: dict[int, FieldSet] = field(default_factory=lambda: dict(DEFAULT_FIELDS))
    obstacle: float | None = None
    fault: bool = False

    @property
    def code(self) -> int:
        """The field-set code the outputs request now."""
        return self.outputs & CODE_MASK

    @property
    def active(self) -> FieldSet | None:
        """The field set the scanner uses, None while it is faulted (or the code names no set)."""
        return None if self.fault else self.fields.get(self.code)

    def refresh(self) -> None:
        active = self.active
        near = self.obstacle
        signals = {
            PROTECTIVE_CLEAR: active is not None and (near is None or near > active.protective),
            WARNING_CLEAR: active is not None and (near is None or near > active.warning),
            SCANNER_OK: active is not None,
        }
        for channel, on in signals.items():
            self.set_input(channel, on)


class ZoneSim(Io8Sim):
    """The module with its scanner as a Modbus TCP server (see `Io8Sim`); on an RTU line use
    `ModuleLine(bus, {4: ZoneModel()})`."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, unit: int = 1, model: ZoneModel | None = None,
                 tick: float = TICK) -> None:
        self.zones = model if model is not None else ZoneModel()
        super().__init__(host=host, port=port, unit=unit, model=self.zones, tick=tick)
