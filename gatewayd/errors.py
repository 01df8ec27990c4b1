"""Every error gatewayd raises, in one tree.

    GatewayError
    ├── ConfigError            the map is invalid; carries every Problem found (exit 78, EX_CONFIG)
    ├── TransportError         the link to a bus failed: connect refused, connection lost, port gone
    │   ├── DeviceTimeout      a request got no answer within the timeout
    │   │   └── FrameError     the answer was unusable: CRC error, or a frame that does not fit the request
    │   └── LinkDown           a shared bus is down and backing off (runtime/link.py)
    ├── DeviceError            the device answered, but with a protocol exception (e.g. Modbus code 2)
    ├── EncodeError            a value cannot be put on the wire (NaN, out of the encoding's range)
    ├── SegmentError           a shm segment or semaphore cannot be created, opened or used
    │   ├── PermissionProblem  it exists with an owner or mode this process cannot use
    │   └── LayoutMismatch     a peer was built for another struct than the running gatewayd's (shm/peer.py)
    ├── RemoteError            a robot queried over zenoh did not answer, or answered an error (ctl/remote.py)
    └── ValueSyntax            a gatewayctl FIELD=VALUE that does not parse as the field's type (ctl/write.py)

Transport errors and device timeouts mark a device COMM_LOST; device errors mark DEVICE_ERROR.
"""

from __future__ import annotations

from dataclasses import dataclass


class GatewayError(Exception):
    """Base of every error gatewayd raises on purpose."""


@dataclass(frozen=True, slots=True)
class Problem:
    """One mistake in a map, located at the offending YAML value (1-based line and column).

    `via` names the device whose `profile:` pulled in the file, for problems inside a device profile
    (`path` is then relative to the profile file).
    """

    file: str
    line: int
    column: int
    path: str
    message: str
    hint: str | None = None
    warning: bool = False
    via: str | None = None

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}:{self.column}: "
        via = f"(via {self.via}) " if self.via else ""
        key = f"{self.path}: " if self.path else ""
        hint = f" ({self.hint})" if self.hint else ""
        kind = "warning: " if self.warning else ""
        return f"{where}{kind}{via}{key}{self.message}{hint}"


class ConfigError(GatewayError):
    """The map is invalid. `problems` lists every error found, in file order."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


class TransportError(GatewayError):
    """The link to a bus failed; the device is COMM_LOST until it reconnects."""


class DeviceTimeout(TransportError):
    """A request got no answer in time."""


class FrameError(DeviceTimeout):
    """A reply arrived but could not be used (CRC error, wrong length, unit, function or echo).

    A subclass of DeviceTimeout on purpose: as with silence, the request failed and nothing is known about
    the device's state, so the unit is backed off on its own and the link (a shared RS-485 line) stays up.
    Modbus masters treat a corrupt reply like no reply (Modbus over serial line v1.02, 2.4.1).
    """


class LinkDown(TransportError):
    """The link is down and `ensure()` did not (or may not yet) bring it back; the backoff is already running."""


class DeviceError(GatewayError):
    """The device answered with a protocol exception; `code` is the protocol's exception code."""

    def __init__(self, message: str, code: int | None = None) -> None:
        self.code = code
        super().__init__(message)


class EncodeError(GatewayError):
    """A command value cannot be encoded for the wire (NaN, infinite, or out of the encoding's range)."""


class SegmentError(GatewayError):
    """A segment or its semaphore cannot be created, opened or used."""


class PermissionProblem(SegmentError):
    """A segment exists with an owner or mode this process cannot use; the message says what to do."""


class LayoutMismatch(SegmentError):
    """The running gatewayd's struct (sidecar layout hash and size) is not the one this peer was built for."""


class RemoteError(GatewayError):
    """The robot did not answer, or answered with an error."""


class ValueSyntax(GatewayError):
    """A FIELD=VALUE whose value does not parse as the field's type."""
