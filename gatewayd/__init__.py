"""gatewayd: a fieldbus gateway daemon that mirrors device points into ROBIN shared-memory segments."""

__version__ = "0.1.0"
