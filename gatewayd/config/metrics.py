"""The map's `metrics:` section: where gatewayd serves its Prometheus metrics (docs/metrics.md).

    metrics:
      listen: 127.0.0.1:9102     # HOST:PORT; an IPv6 host in brackets, quoted: "[::1]:9102"; a bare port: 127.0.0.1

Off when absent (or null); `metrics: {}` listens on 127.0.0.1:9102. The host is an IP address, never a name
(the daemon binds one address and resolves nothing); one that is not loopback is allowed and warned about, as
zenoh's listen locators are: it opens a port to the network.
"""

from __future__ import annotations

import ipaddress
import re

from gatewayd.config.reading import Report, check_keys, describe, value_of
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode
from gatewayd.model import MetricsSettings

METRICS_KEYS = ("listen",)

_HOST_PORT = re.compile(r"(\[[^\]]*\]|[^:\[\]]*):([0-9]+)\Z")
_FORM = 'write HOST:PORT, e.g. 127.0.0.1:9102; an IPv6 host in brackets, quoted: "[::1]:9102"'


def parse_metrics(report: Report, top: MapNode) -> MetricsSettings | None:
    """The MetricsSettings of the map, None when it has no `metrics:` section (metrics are off by default)."""
    node = value_of(report, top, "metrics", "")
    if node is None:
        return None
    if not isinstance(node, MapNode):
        report.error(node, "metrics", f"expected a mapping, got {describe(node)}")
        return None
    check_keys(report, node, "metrics", METRICS_KEYS)
    value = value_of(report, node, "listen", "metrics")
    return MetricsSettings() if value is None else _listen(report, value, "metrics.listen")


def _listen(report: Report, value: Node, path: str) -> MetricsSettings:
    """The address of `listen:` (the defaults, once the mistake is recorded: the map has an error anyway)."""
    text = value.value if isinstance(value, ScalarNode) else None
    if isinstance(text, int) and not isinstance(text, bool):
        return _settings(report, value, path, MetricsSettings().host, text)
    if not isinstance(text, str):
        report.error(value, path, f"expected HOST:PORT such as 127.0.0.1:9102, got {describe(value)}", _FORM)
        return MetricsSettings()
    m = _HOST_PORT.match(text)
    if m is None:
        report.error(value, path, f"'{text}' is not HOST:PORT", _FORM)
        return MetricsSettings()
    host, port = m.group(1), int(m.group(2))
    if not host:
        report.error(value, path, f"'{text}' names no host",
                     "write 127.0.0.1:PORT for this machine only, or 0.0.0.0:PORT for every IPv4 interface")
        return MetricsSettings()
    bracketed = host.startswith("[")
    try:
        address = ipaddress.ip_address(host[1:-1] if bracketed else host)
    except ValueError:
        report.error(value, path, f"'{host}' is not an IP address",
                     "write 127.0.0.1 or [::1]: gatewayd binds one address and resolves no names")
        return MetricsSettings()
    if bracketed != (address.version == 6):
        report.error(value, path, f"'{text}' is not HOST:PORT", _FORM)
        return MetricsSettings()
    return _settings(report, value, path, str(address), port)


def _settings(report: Report, value: Node, path: str, host: str, port: int) -> MetricsSettings:
    if not 1 <= port <= 65535:
        report.error(value, path, f"port {port} is out of range 1..65535")
        return MetricsSettings()
    settings = MetricsSettings(host, port)
    if not ipaddress.ip_address(host).is_loopback:
        report.warn(value, path, f"gatewayd will serve its metrics to the network on {settings.listen}",
                    "it shows every device, bus and segment to anyone who connects: listen on 127.0.0.1 behind "
                    "a local agent or tunnel, or let only the scraper in (the unit's IPAddressAllow, "
                    "docs/metrics.md)")
    return settings
