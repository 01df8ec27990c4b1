"""What each profile a map can use offers — file, shadowing, parameters, segments — for `gatewayctl profiles`."""

from __future__ import annotations

from dataclasses import dataclass

from gatewayd.config.expand import PROFILE_DEVICE_KEYS
from gatewayd.config.params import Parameter, parse_parameters
from gatewayd.config.profiles import ProfileFile, ProfileLibrary
from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import MapNode, ScalarNode
from gatewayd.errors import Problem


@dataclass(frozen=True, slots=True)
class ProfileInfo:
    """One profile as listed: its file, description, parameters and (segment, direction) pairs.

    `problems` are those found reading the file and its declarations; the full check happens when a map
    uses the profile (`gatewayctl validate`).
    """

    source: ProfileFile
    description: str | None
    parameters: tuple[Parameter, ...]
    segments: tuple[tuple[str, str], ...]
    problems: tuple[Problem, ...]


def catalog(library: ProfileLibrary) -> list[ProfileInfo]:
    """Every profile of the library, by name."""
    return [_info(library, source) for source in library.files()]


def _info(library: ProfileLibrary, source: ProfileFile) -> ProfileInfo:
    loaded = library.load(source.name)
    report = Report(source.file)
    for problem in loaded.problems if loaded is not None else ():
        report.add(problem)
    root = loaded.root if loaded is not None else None
    if not isinstance(root, MapNode):
        return ProfileInfo(source, None, (), (), tuple(report.in_file_order()))
    params = parse_parameters(report, root, PROFILE_DEVICE_KEYS)
    return ProfileInfo(source, _text(root, "description"), tuple(params.values()), _segments(root),
                       tuple(report.in_file_order()))  # fmt: skip


def _text(node: MapNode, key: str) -> str | None:
    entry = node.entry(key)
    value = entry.value if entry is not None else None
    return value.value if isinstance(value, ScalarNode) and isinstance(value.value, str) else None


def _segments(root: MapNode) -> tuple[tuple[str, str], ...]:
    entry = root.entry("segments")
    if entry is None or not isinstance(entry.value, MapNode):
        return ()
    return tuple(
        (seg.name, (_text(seg.value, "direction") if isinstance(seg.value, MapNode) else None) or "?")
        for seg in entry.value.entries
    )
