"""A device that says `profile: NAME`: the profile's segments with parameters, overrides, base and prefix applied.

The profile's YAML tree is rewritten for the device — `${param}` values substituted, override keys merged
into their fields, `base` added to every table address, `prefix` put before every segment name — and then
parsed by the same functions as a map's own segments, so the result is an ordinary Device and nothing
downstream knows a profile was involved. Problems are told by `gatewayd.config.scope.DeviceScope`.
docs/profiles.md describes the format.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from gatewayd.config.checks import Sites, overlapping_writes
from gatewayd.config.devices import SETTING_KEYS, Settings, Writes, check_unit, parse_segment, parse_settings
from gatewayd.config.names import check_name
from gatewayd.config.params import Parameter, check_value, parse_parameters, references, substitute
from gatewayd.config.profiles import LoadedProfile, ProfileLibrary
from gatewayd.config.reading import (
    Report,
    as_map,
    check_keys,
    get_int,
    get_map,
    get_str,
    is_null,
    join,
    value_of,
)
from gatewayd.config.scope import DeviceScope
from gatewayd.config.structs import StructTable
from gatewayd.config.wire import MAX_ADDRESS, TABLE_KEYS
from gatewayd.config.yamlmarks import Entry, MapNode, Node, ScalarNode
from gatewayd.hints import did_you_mean
from gatewayd.model import Device, Segment

PROFILE_KEYS = ("description", "parameters", "types", "segments", *SETTING_KEYS)
PROFILE_DEVICE_KEYS = ("bus", "unit_id", "profile", "base", "prefix", *SETTING_KEYS, "overrides")
SEGMENTS_GIVEN = (
    "a device with a profile takes its segments from the profile; change them with overrides:, "
    "or drop profile: and write every segment"
)
NO_TYPE_PARAMETERS = "parameters cannot be used under types: a struct type is shared by every device using it"
_PREFIX = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,99}")

# (segment name, field name, field node) -> the field node to use instead, or None when it cannot be
FieldRewrite = Callable[[str, str, MapNode], MapNode | None]


@dataclass(slots=True)
class Profiles:
    """What profile devices need from the whole map: where profiles are, bus kinds, struct types and sites."""

    library: ProfileLibrary
    bus_kinds: Mapping[str, str | None]
    structs: StructTable
    sites: Sites
    _declared: set[str] = field(default_factory=set)

    def declare_types(self, report: Report, devices: MapNode | None) -> None:
        """Before any device is parsed: declare the `types:` of each profile the map uses, reported through
        the first device that uses it."""
        for entry in devices.entries if devices is not None else ():
            anchor, loaded = self._used(entry)
            if anchor is None or loaded is None or loaded.source.name in self._declared:
                continue
            self._declared.add(loaded.source.name)
            root = loaded.root
            types = root.entry("types") if isinstance(root, MapNode) else None
            if types is None or not isinstance(types.value, MapNode):
                continue  # a broken types: is reported with the rest of the profile
            scope = DeviceScope(report, join("devices", entry.name), loaded.source.file, anchor)
            for at, path in references(types.value, "types"):
                scope.error(at, path, NO_TYPE_PARAMETERS)
            self.structs.declare(scope, types.value, loaded.source.name)

    def _used(self, entry: Entry) -> tuple[ScalarNode | None, LoadedProfile | None]:
        """The `profile:` value of a device entry and the profile it names, if both are there."""
        device = entry.value
        given = device.entry("profile") if isinstance(device, MapNode) else None
        if given is None or not isinstance(given.value, ScalarNode) or not isinstance(given.value.value, str):
            return None, None
        return given.value, self.library.load(given.value.value)

    def device(self, report: Report, name: str, mapping: MapNode, path: str) -> Device | None:
        """The Device a profile device expands to, or None when it (or its profile) is wrong."""
        profile = get_str(report, mapping, "profile", path, required=True)
        anchor = value_of(report, mapping, "profile", path)
        if profile is None or anchor is None:
            return None
        loaded = self.library.load(profile)
        if loaded is None:
            hint = did_you_mean(profile, self.library.names()) or f"profiles are read from {self.library.searched()}"
            report.error(anchor, join(path, "profile"), f"unknown profile '{profile}'", hint)
            return None
        scope = DeviceScope(report, path, loaded.source.file, anchor)
        root = _root(scope, loaded)
        if root is None:
            return None
        params = parse_parameters(scope, root, PROFILE_DEVICE_KEYS)
        check_keys(report, mapping, path, (*PROFILE_DEVICE_KEYS, *params), {"segments": SEGMENTS_GIVEN})
        values = _values(report, mapping, path, profile, params)
        segments_node = get_map(scope, root, "segments", "", required=True)
        base, base_ok = _base(report, mapping, path)
        prefix = _prefix(report, mapping, path)
        if values is None:
            parse_settings(report, mapping, path, self.bus_kinds)
            return None
        settings = parse_settings(scope, _with_defaults(scope, root, mapping, values), path, self.bus_kinds)
        if segments_node is None or prefix is None or not base_ok:
            return None
        tree = substitute(scope, segments_node, values, "segments")
        tree, overridden = _override(report, scope, mapping, path, profile, tree)
        tree, rebased = _rebase(report, mapping, path, tree, base)
        if not isinstance(tree, MapNode):
            return None
        segments = self._segments(scope, tree, (path, prefix, profile), settings, mapping)
        if segments is None or not check_unit(report, mapping, path, self.bus_kinds, settings, segments):
            return None
        if not (overridden and rebased) or scope.has_errors:
            return None
        return settings.device(name, segments)

    def _segments(
        self,
        scope: DeviceScope,
        tree: MapNode,
        names: tuple[str, str, str],
        settings: Settings,
        mapping: MapNode,
    ) -> tuple[Segment, ...] | None:
        """Parse the rewritten segments; record their names and writes, located at the device in the map."""
        path, prefix, profile = names
        if not tree.entries:
            scope.error(tree, "segments", "a profile needs at least one segment")
        at = value_of(scope, mapping, "prefix", path) or scope.anchor
        own = Sites()
        types = self.structs.view(profile)
        segments: list[Segment] = []
        ok = True
        for entry in tree.entries:
            inside, full = join("segments", entry.name), prefix + entry.name
            written = join(join(path, "segments"), full)  # where `validate --expand` writes it
            key = ScalarNode(entry.key.line, entry.key.column, full, full, entry.key.file)
            named = check_name(scope, key, inside, "segment")
            if named:
                self.sites.segments.append((ScalarNode(at.line, at.column, full, full, at.file), written))
                self.sites.from_profiles.add(written)
            writes: Writes = []
            segment = parse_segment(scope, full, entry.value, inside, types, writes)
            for field_path, to_node, target in writes:
                if settings.bus is not None:
                    own.add_write(settings.bus, settings.unit_id, target, to_node, join(field_path, "to"))
                    where = join(join(join(written, "fields"), target.name), "to")
                    self.sites.add_write(settings.bus, settings.unit_id, target, at, where, group=path)
            ok = ok and named and segment is not None
            if segment is not None:
                segments.append(segment)
        overlapping_writes(scope, own)
        return tuple(segments) if ok and segments else None


def _root(scope: DeviceScope, loaded: LoadedProfile) -> MapNode | None:
    """The profile's top mapping, its reading problems and top-level keys reported; None if there is none."""
    for problem in loaded.problems:
        scope.add(problem)
    if loaded.root is None:
        if not loaded.problems:
            empty = ScalarNode(1, 1, None, "", loaded.source.file)
            scope.error(empty, "", "the profile is empty", "it needs segments:")
        return None
    root = as_map(scope, loaded.root, "")
    if root is not None:
        check_keys(scope, root, "", PROFILE_KEYS)
        get_str(scope, root, "description", "")
        get_map(scope, root, "types", "")  # declared before any device (Profiles.declare_types); only its form
    return root


def _values(
    report: Report, mapping: MapNode, path: str, profile: str, params: Mapping[str, Parameter]
) -> dict[str, Node | None] | None:
    """Each parameter's value node — the device's, else the default (None: optional and unset); None when a
    value is wrong or a required one is missing."""
    values: dict[str, Node | None] = {}
    ok = True
    for param in params.values():
        given = value_of(report, mapping, param.name, path)
        if given is not None:
            ok = check_value(report, param, given, join(path, param.name)) and ok
            values[param.name] = given
        elif param.default is None:
            unit = f", {param.unit}" if param.unit else ""
            message = f"profile {profile} needs parameter '{param.name}' ({param.type}{unit})"
            report.error(mapping, path, message, param.description)
            ok = False
        else:
            values[param.name] = None if is_null(param.default) else param.default
    return values if ok else None


def _base(report: Report, mapping: MapNode, path: str) -> tuple[int, bool]:
    base = get_int(report, mapping, "base", path, 0, MAX_ADDRESS)
    return (0, value_of(report, mapping, "base", path) is None) if base is None else (base, True)


def _prefix(report: Report, mapping: MapNode, path: str) -> str | None:
    """The segment-name prefix ("" when none); None when it is wrong (recorded)."""
    prefix = get_str(report, mapping, "prefix", path)
    if prefix is None:
        return None if value_of(report, mapping, "prefix", path) is not None else ""
    if _PREFIX.fullmatch(prefix) is None:
        at = value_of(report, mapping, "prefix", path) or mapping
        message = f"prefix '{prefix}' cannot start a segment name"
        report.error(at, join(path, "prefix"), message, "letters, digits and _, not starting with a digit, at most 100")
        return None
    return prefix


def _with_defaults(scope: DeviceScope, root: MapNode, mapping: MapNode, values: Mapping[str, Node | None]) -> MapNode:
    """The device's mapping plus the profile's defaults of the settings it does not give itself."""
    defaults = tuple(
        Entry(e.key, substitute(scope, e.value, values, e.name))
        for e in root.entries
        if e.name in SETTING_KEYS and mapping.entry(e.name) is None
    )
    return MapNode(mapping.line, mapping.column, (*defaults, *mapping.entries), mapping.file)


def _override(
    report: Report, scope: DeviceScope, mapping: MapNode, path: str, profile: str, tree: Node
) -> tuple[Node, bool]:
    """The tree with each `overrides: {SEGMENT: {FIELD: {KEY: value}}}` key put in place of the profile's."""
    overrides = get_map(report, mapping, "overrides", path)
    if overrides is None or not isinstance(tree, MapNode):
        return tree, value_of(report, mapping, "overrides", path) is None or overrides is not None
    opath = join(path, "overrides")
    wanted: dict[tuple[str, str], MapNode] = {}
    ok = True
    for seg in overrides.entries:
        spath = join(opath, seg.name)
        fields = _fields_of(tree, seg.name)
        if tree.entry(seg.name) is None:
            names = [e.name for e in tree.entries]
            hint = did_you_mean(seg.name, names) or f"its segments, named without any prefix: {', '.join(names)}"
            report.error(seg.key, spath, f"profile {profile} has no segment '{seg.name}'", hint)
            ok = False
            continue
        seg_map = as_map(report, seg.value, spath)
        for over in seg_map.entries if seg_map is not None else ():
            fpath = join(spath, over.name)
            if fields is not None and fields.entry(over.name) is None:
                names = [e.name for e in fields.entries]
                message = f"segment {seg.name} of profile {profile} has no field '{over.name}'"
                hint = did_you_mean(over.name, names) or f"its fields: {', '.join(names)}"
                report.error(over.key, fpath, message, hint)
                ok = False
                continue
            keys = as_map(report, over.value, fpath)
            if keys is not None:
                wanted[(seg.name, over.name)] = keys
                scope.move(f"segments.{seg.name}.fields.{over.name}", fpath)
        ok = ok and seg_map is not None

    def merge(segment: str, name: str, node: MapNode) -> MapNode:
        keys = wanted.get((segment, name))
        return node if keys is None else _merged(node, keys)

    return _each_field(tree, merge)[0], ok


def _merged(base: MapNode, over: MapNode) -> MapNode:
    """`base` with `over`'s keys in place of its own (kept in base's order), and new keys after them."""
    entries = [over.entry(e.name) or e for e in base.entries]
    entries += [e for e in over.entries if base.entry(e.name) is None]
    return MapNode(base.line, base.column, tuple(entries), base.file)


def _rebase(report: Report, mapping: MapNode, path: str, tree: Node, base: int) -> tuple[Node, bool]:
    """The tree with `base` added to every table address of every field's `from:` and `to:`."""
    if base == 0 or not isinstance(tree, MapNode):
        return tree, True
    past: list[str] = []  # the addresses base moves past the end, as "segments.S.fields.F.from.holding N"

    def shift(segment: str, name: str, node: MapNode) -> MapNode:
        entries = list(node.entries)
        for i, wire_entry in enumerate(entries):
            wire = wire_entry.value
            if wire_entry.name not in ("from", "to") or not isinstance(wire, MapNode):
                continue
            moved = []
            for e in wire.entries:
                v = e.value
                if e.name in TABLE_KEYS and isinstance(v, ScalarNode) and type(v.value) is int:
                    if v.value + base > MAX_ADDRESS:
                        past.append(f"segments.{segment}.fields.{name}.{wire_entry.name}.{e.name} {v.value}")
                    else:
                        e = Entry(e.key, ScalarNode(v.line, v.column, v.value + base, str(v.value + base), v.file))
                moved.append(e)
            entries[i] = Entry(wire_entry.key, MapNode(wire.line, wire.column, tuple(moved), wire.file))
        return MapNode(node.line, node.column, tuple(entries), node.file)

    shifted, _ = _each_field(tree, shift)
    if past:
        more = f" (and {len(past) - 1} more)" if len(past) > 1 else ""
        at = value_of(report, mapping, "base", path) or mapping
        report.error(at, join(path, "base"), f"base {base} moves {past[0]}{more} past the last address {MAX_ADDRESS}")
    return shifted, not past


def _fields_of(tree: MapNode, segment: str) -> MapNode | None:
    entry = tree.entry(segment)
    fields = entry.value.entry("fields") if entry is not None and isinstance(entry.value, MapNode) else None
    return fields.value if fields is not None and isinstance(fields.value, MapNode) else None


def _each_field(tree: MapNode, rewrite: FieldRewrite) -> tuple[MapNode, bool]:
    """The segments tree with every field mapping rewritten (malformed parts are left for the parser); False
    if any rewrite failed."""
    ok = True
    segments = []
    for seg in tree.entries:
        fields = _fields_of(tree, seg.name)
        if fields is None or not isinstance(seg.value, MapNode):
            segments.append(seg)
            continue
        new_fields = []
        for f in fields.entries:
            new = rewrite(seg.name, f.name, f.value) if isinstance(f.value, MapNode) else f.value
            ok = ok and new is not None
            new_fields.append(Entry(f.key, new or f.value))
        fields_node = MapNode(fields.line, fields.column, tuple(new_fields), fields.file)
        seg_entries = tuple(Entry(e.key, fields_node) if e.name == "fields" else e for e in seg.value.entries)
        segments.append(Entry(seg.key, MapNode(seg.value.line, seg.value.column, seg_entries, seg.value.file)))
    return MapNode(tree.line, tree.column, tuple(segments), tree.file), ok
