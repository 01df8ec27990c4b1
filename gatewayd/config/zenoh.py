"""The map's `zenoh:` section: how gatewayd reaches a zenoh network (ROS 2 over rmw_zenoh, and the fleet).

    zenoh:
      mode: client                       # client (default) or peer
      connect: [tcp/127.0.0.1:7447]      # rmw_zenohd's default
      listen: []                         # nothing listens unless configured
      ros2: {domain_id: 0, node: gatewayd, namespace: /robot1, distro: jazzy, attachment: compact}
      fleet: {robot: robot1}
      config: zenoh.json5                # optional: a zenoh JSON5 config (TLS, access control), map-relative

Off when absent. `ros2: false` keeps the fleet side only. Locators are `tcp/HOST:PORT` or `tls/HOST:PORT`;
a listen locator that is not loopback is allowed and warned about (it opens a port to the network).
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path

from gatewayd.config.reading import (
    Report,
    check_keys,
    describe,
    get_int,
    get_map,
    get_str,
    join,
    value_of,
)
from gatewayd.config.yamlmarks import MapNode, Node, ScalarNode, SeqNode
from gatewayd.hints import did_you_mean
from gatewayd.model import Ros2Settings, ZenohSettings

ZENOH_KEYS = ("mode", "connect", "listen", "ros2", "fleet", "config")
ROS2_KEYS = ("domain_id", "node", "namespace", "distro", "attachment", "package")
FLEET_KEYS = ("robot",)
MODES = ("client", "peer")
ATTACHMENTS = ("compact", "keyed")
# ROS 2 distros whose message definitions rosbags ships (rolling: its LATEST store); see gatewayd.zenoh.typehash.
DISTROS = ("humble", "iron", "jazzy", "kilted", "lyrical", "rolling")
ATTACHMENT_HINT = ("compact (33 bytes) for Jazzy >= 0.2.4, Kilted, Lyrical, Rolling >= 0.6.0 and Humble >= 0.1.2; "
                   "keyed (77 bytes) for Jazzy 0.2.0-0.2.3, Rolling 0.3.0-0.5.0 and Humble 0.1.0-0.1.1 "
                   "(the wrong one crashes ROS subscribers)")
MAX_DOMAIN_ID = 232  # the largest ROS_DOMAIN_ID ROS 2 accepts

_LOCATOR = re.compile(r"(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-_]+):(\d{1,5})\Z")
_NODE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_PACKAGE = re.compile(r"[a-z][a-z0-9_]*\Z")
_NS_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_CHUNK = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*\Z")


def parse_zenoh(report: Report, top: MapNode) -> ZenohSettings | None:
    """The ZenohSettings of the map, None when it has no `zenoh:` section (zenoh is off by default)."""
    node = value_of(report, top, "zenoh", "")
    if node is None:
        return None
    if not isinstance(node, MapNode):
        report.error(node, "zenoh", f"expected a mapping, got {describe(node)}")
        return None
    path = "zenoh"
    check_keys(report, node, path, ZENOH_KEYS)
    defaults = ZenohSettings()
    mode = _choice(report, node, "mode", path, MODES) or defaults.mode
    connect = _locators(report, node, "connect", path, listen=False)
    listen = _locators(report, node, "listen", path, listen=True)
    ros2 = _ros2(report, node, path)
    robot = _fleet(report, node, path)
    config = _config_file(report, node, path)
    return ZenohSettings(
        mode=mode,
        connect=defaults.connect if connect is None else connect,
        listen=defaults.listen if listen is None else listen,
        ros2=ros2,
        robot=robot,
        config=config,
    )


def _choice(report: Report, node: MapNode, key: str, path: str, choices: tuple[str, ...],
            hint: str | None = None) -> str | None:
    value = get_str(report, node, key, path)
    if value is None:
        return None
    if value not in choices:
        entry = node.entry(key)
        assert entry is not None
        report.error(entry.value, join(path, key), f"{key} '{value}' is not one of {', '.join(choices)}",
                     did_you_mean(value, choices) or hint)
        return None
    return value


def _locators(report: Report, node: MapNode, key: str, path: str, *, listen: bool) -> tuple[str, ...] | None:
    value = value_of(report, node, key, path)
    if value is None:
        entry = node.entry(key)
        return () if entry is not None else None  # `listen:` with nothing: none
    items: tuple[Node, ...] = value.items if isinstance(value, SeqNode) else (value,)
    out: list[str] = []
    for n, item in enumerate(items):
        where = f"{join(path, key)}[{n}]" if isinstance(value, SeqNode) else join(path, key)
        locator = _locator(report, item, where, listen)
        if locator is not None:
            out.append(locator)
    return tuple(out)


def _locator(report: Report, item: Node, where: str, listen: bool) -> str | None:
    text = item.value if isinstance(item, ScalarNode) else None
    if not isinstance(text, str):
        report.error(item, where, f"expected a locator such as tcp/127.0.0.1:7447, got {describe(item)}")
        return None
    m = _LOCATOR.match(text)
    if m is None:
        report.error(item, where, f"'{text}' is not a zenoh locator",
                     "write tcp/HOST:PORT or tls/HOST:PORT (an IPv6 host in brackets)")
        return None
    host, port = m.group(2), int(m.group(3))
    if port > 65535 or (port == 0 and not listen):
        report.error(item, where, f"port {port} is out of range {0 if listen else 1}..65535")
        return None
    if listen and not _loopback(host):
        report.warn(item, where, f"gatewayd will accept zenoh connections from the network on {text}",
                    "use TLS and access control (see docs/zenoh.md), or listen on 127.0.0.1 only")
    return text


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _ros2(report: Report, node: MapNode, path: str) -> Ros2Settings | None:
    entry = node.entry("ros2")
    if entry is None:
        return Ros2Settings()
    if isinstance(entry.value, ScalarNode) and entry.value.value is False:
        return None  # the fleet side only
    mapping = get_map(report, node, "ros2", path)
    if mapping is None:
        return Ros2Settings()
    here = join(path, "ros2")
    check_keys(report, mapping, here, ROS2_KEYS)
    d = Ros2Settings()
    domain = get_int(report, mapping, "domain_id", here, 0, MAX_DOMAIN_ID)
    name = get_str(report, mapping, "node", here)
    if name is not None and not _NODE.match(name):
        _at(report, mapping, "node", here, f"'{name}' is not a ROS node name",
            "letters, digits and _, not starting with a digit; the namespace goes in namespace:")
        name = None
    namespace = _namespace(report, mapping, here)
    distro = _choice(report, mapping, "distro", here, DISTROS)
    attachment = _choice(report, mapping, "attachment", here, ATTACHMENTS, ATTACHMENT_HINT)
    package = get_str(report, mapping, "package", here)
    if package is not None and not _PACKAGE.match(package):
        _at(report, mapping, "package", here, f"'{package}' is not a ROS package name",
            "lowercase letters, digits and _, starting with a letter (what `codegen ros2 --package` was given, "
            "plus _msgs)")
        package = None
    return Ros2Settings(
        domain_id=d.domain_id if domain is None else domain,
        node=name or d.node,
        namespace=namespace or d.namespace,
        distro=distro or d.distro,
        attachment=attachment or d.attachment,
        package=package,
    )


def _namespace(report: Report, mapping: MapNode, path: str) -> str | None:
    ns = get_str(report, mapping, "namespace", path)
    if ns is None:
        return None
    parts = ns.strip("/").split("/") if ns.strip("/") else []
    if not ns.startswith("/") or "//" in ns or any(not _NS_TOKEN.match(p) for p in parts):
        _at(report, mapping, "namespace", path, f"'{ns}' is not an absolute ROS namespace",
            "write /robot1 or /site/robot1: names of letters, digits and _ after each /")
        return None
    return "/" + "/".join(parts)


def _fleet(report: Report, node: MapNode, path: str) -> str | None:
    mapping = get_map(report, node, "fleet", path)
    if mapping is None:
        return None
    here = join(path, "fleet")
    check_keys(report, mapping, here, FLEET_KEYS)
    robot = get_str(report, mapping, "robot", here, required=True)
    if robot is not None and not _CHUNK.match(robot):
        _at(report, mapping, "robot", here, f"'{robot}' cannot name a robot in zenoh keys",
            "letters, digits, _ . - only (it becomes one chunk of gatewayd/<robot>/...)")
        return None
    return robot


def _config_file(report: Report, node: MapNode, path: str) -> str | None:
    name = get_str(report, node, "config", path)
    if name is None:
        return None
    entry = node.entry("config")
    assert entry is not None
    file = Path(name) if Path(name).is_absolute() else Path(entry.value.file or report.file).parent / name
    if not file.is_file():
        report.error(entry.value, join(path, "config"), f"no zenoh config file '{name}'",
                     "a JSON5 file, absolute or relative to the map's directory")
        return None
    import zenoh  # only when a site gives a file: the map is checked by zenoh's own parser

    try:
        zenoh.Config.from_file(str(file))
    except Exception as exc:  # zenoh raises its own ZError (and others) for any unreadable config
        report.error(entry.value, join(path, "config"), f"zenoh cannot read {file}: {exc}")
        return None
    return str(file.resolve())


def _at(report: Report, mapping: MapNode, key: str, path: str, message: str, hint: str | None = None) -> None:
    entry = mapping.entry(key)
    assert entry is not None
    report.error(entry.value, join(path, key), message, hint)
