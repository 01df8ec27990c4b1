"""Modbus TCP driver: the MBAP master (`gatewayd.drivers.mbap`), under the name the rest of the code imports.

Until issue 11 this module drove pymodbus's AsyncModbusTcpClient. pymodbus cannot tell a late reply from
the answer to the next request (its server even stamps a late reply with the newest transaction id), so
that driver had to reconnect after every timeout; the MBAP master checks transaction ids itself, drops a
late reply, and keeps the connection. pymodbus stays for the simulators, the tests' peers and the
benchmarks' baseline.
"""

from __future__ import annotations

from gatewayd.drivers.mbap import MbapDriver

ModbusTcpDriver = MbapDriver  # the driver of `modbus_tcp` buses

__all__ = ["ModbusTcpDriver"]
