"""The `zenoh:` section (gatewayd/config/zenoh.py) and the session config built from it (gatewayd/zenoh/session.py).

Bad maps with their located errors are tests/maps/bad/zenoh.yaml; the issue's form is tests/maps/good/zenoh.yaml.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gatewayd.config import validate
from gatewayd.model import Ros2Settings, ZenohSettings
from gatewayd.zenoh.session import zenoh_config

BASE = """\
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
"""


def parsed(tmp_path: Path, zenoh: str) -> tuple[ZenohSettings | None, list[str]]:
    path = tmp_path / "map.yaml"
    path.write_text(BASE + zenoh)
    config, problems = validate(path)
    return (config.zenoh if config else None), [str(p).split(":", 1)[1] for p in problems]


def test_absent_means_off(tmp_path: Path) -> None:
    """No zenoh: section, no zenoh (the default)."""
    assert parsed(tmp_path, "") == (None, [])


def test_the_issue_form_and_the_defaults(tmp_path: Path) -> None:
    """The issue's keys become the model; an empty section takes every default (client to 127.0.0.1:7447)."""
    got, problems = parsed(tmp_path, "zenoh:\n  mode: peer\n  connect: [\"tcp/[::1]:7447\"]\n  listen: "
                                     "[tcp/127.0.0.1:7448]\n  ros2: {domain_id: 3, node: gw, namespace: /a/b/, "
                                     "distro: kilted, attachment: keyed}\n  fleet: {robot: r-1}\n")
    assert problems == []
    assert got == ZenohSettings("peer", ("tcp/[::1]:7447",), ("tcp/127.0.0.1:7448",),
                                Ros2Settings(3, "gw", "/a/b", "kilted", "keyed"), "r-1")
    assert parsed(tmp_path, "zenoh: {}\n") == (ZenohSettings(), [])


def test_ros2_false_keeps_the_fleet_side_only(tmp_path: Path) -> None:
    """`ros2: false`: no ROS 2 publishing, the fleet values and queries only."""
    got, _ = parsed(tmp_path, "zenoh:\n  ros2: false\n  fleet: {robot: r1}\n")
    assert got is not None and got.ros2 is None and got.robot == "r1"


def test_a_config_file_is_resolved_next_to_the_map_and_read_by_zenoh(tmp_path: Path) -> None:
    """`config:` is map-relative, checked by zenoh's own parser when the map is read."""
    (tmp_path / "z.json5").write_text("{ transport: { link: { tx: { lease: 5000 } } } }")
    got, problems = parsed(tmp_path, "zenoh:\n  config: z.json5\n")
    assert problems == [] and got is not None and got.config == str((tmp_path / "z.json5").resolve())
    (tmp_path / "z.json5").write_text("{ mode: 42 ")
    got, problems = parsed(tmp_path, "zenoh:\n  config: z.json5\n")
    assert got is None and len(problems) == 1 and "zenoh.config: zenoh cannot read" in problems[0]


def _json(cfg: object, key: str) -> object:
    return json.loads(cfg.get_json(key))  # type: ignore[attr-defined]


def test_multicast_is_off_whatever_the_file_says(tmp_path: Path) -> None:
    """The project's rule, enforced in code: multicast scouting off; gossip only in peer mode."""
    file = tmp_path / "z.json5"
    file.write_text('{ scouting: { multicast: { enabled: true }, gossip: { enabled: true } } }')
    client = zenoh_config(ZenohSettings(config=str(file)))
    assert _json(client, "scouting/multicast/enabled") is False
    assert _json(client, "scouting/gossip/enabled") is False
    peer = zenoh_config(ZenohSettings(mode="peer"))
    assert _json(peer, "scouting/multicast/enabled") is False and _json(peer, "scouting/gossip/enabled") is True
    assert _json(peer, "timestamping/enabled") is True


def test_map_endpoints_override_the_file_and_defaults_keep_it(tmp_path: Path) -> None:
    """connect/listen given in the map win; left at their defaults the file's endpoints stay; a tool never
    listens."""
    file = tmp_path / "z.json5"
    file.write_text('{ connect: { endpoints: ["tls/router:7447"] }, listen: { endpoints: ["tls/127.0.0.1:7450"] } }')
    kept = zenoh_config(ZenohSettings(config=str(file)))
    assert _json(kept, "connect/endpoints") == ["tls/router:7447"]
    assert _json(kept, "listen/endpoints") == ["tls/127.0.0.1:7450"]
    over = zenoh_config(ZenohSettings(connect=("tcp/127.0.0.1:1",), config=str(file)), listen=False)
    assert _json(over, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    assert _json(over, "listen/endpoints") == []
    plain = zenoh_config(ZenohSettings())
    assert _json(plain, "connect/endpoints") == ["tcp/127.0.0.1:7447"] and _json(plain, "listen/endpoints") == []


@pytest.mark.parametrize("distro", ["humble", "iron", "jazzy", "kilted", "lyrical", "rolling"])
def test_every_accepted_distro_has_a_rosbags_store(distro: str) -> None:
    """What config accepts as a distro, the type store can build (and nothing else)."""
    from gatewayd.config.zenoh import DISTROS
    from gatewayd.zenoh.typehash import STORES, TypeStore

    assert set(DISTROS) == set(STORES)
    assert TypeStore(distro).knows("std_msgs/msg/String")


def test_the_issue_form_map_loads_without_problems() -> None:
    """tests/maps/good/zenoh.yaml (the issue's zenoh: section with mapped segments) loads cleanly."""
    path = Path(__file__).parent / "maps" / "good" / "zenoh.yaml"
    config, problems = validate(path)
    assert problems == [] and config is not None and config.zenoh is not None
    assert config.zenoh.robot == "robot1" and config.zenoh.ros2 == Ros2Settings(namespace="/robot1")


def test_ros2_package_names_the_generated_types_package(tmp_path: Path) -> None:
    """`ros2.package`: the generated types' package as codegen ros2 built it (part of the type hash); a name ROS
    refuses is a located error."""
    got, problems = parsed(tmp_path, "zenoh:\n  ros2: {package: line_one_msgs}\n")
    assert problems == [] and got is not None and got.ros2 is not None and got.ros2.package == "line_one_msgs"
    _, problems = parsed(tmp_path, "zenoh:\n  ros2: {package: Line-One}\n")
    assert len(problems) == 1 and "zenoh.ros2.package" in problems[0] and "not a ROS package name" in problems[0]
