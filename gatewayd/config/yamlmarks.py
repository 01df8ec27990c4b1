"""YAML loading that keeps the 1-based line and column of every key and value, and reports duplicate keys.

PyYAML's `compose` gives nodes with marks; this module turns them into a small immutable tree the parser walks.
Scalars are constructed with YAML 1.1 safe rules (so `0660` unquoted is the integer 432), but mapping keys are
kept as their source text, so a field named `on` or `no` stays a name instead of becoming a boolean.
Every node remembers the file it was read from, so a tree that mixes a map with a device profile still
locates each problem in the right file.
"""

from __future__ import annotations

from dataclasses import dataclass

import yaml
import yaml.constructor
import yaml.nodes

from gatewayd.errors import Problem

_MERGE_TAG = "tag:yaml.org,2002:merge"


@dataclass(frozen=True, slots=True, eq=False)
class ScalarNode:
    """A scalar: its constructed value (str, int, float, bool, None, ...) and its text as written."""

    line: int
    column: int
    value: object
    text: str
    file: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class SeqNode:
    """A YAML sequence."""

    line: int
    column: int
    items: tuple[Node, ...]
    file: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class Entry:
    """One key of a mapping: the key's node (for locating key errors) and its value."""

    key: ScalarNode
    value: Node

    @property
    def name(self) -> str:
        """The key as written (mapping keys are never converted to booleans or numbers)."""
        return self.key.text


@dataclass(frozen=True, slots=True, eq=False)
class MapNode:
    """A YAML mapping in source order; merge keys (`<<`) are already applied, duplicates reported."""

    line: int
    column: int
    entries: tuple[Entry, ...]
    file: str = ""

    def entry(self, key: str) -> Entry | None:
        """The entry of `key`, or None."""
        for e in self.entries:
            if e.name == key:
                return e
        return None


Node = ScalarNode | SeqNode | MapNode


def compose(text: str, file: str) -> tuple[Node | None, list[Problem]]:
    """The document's tree (None when empty or unparsable) and the problems found while reading it."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)
        what = ", ".join(part for part in (exc.context, exc.problem) if part) or "cannot parse"
        return None, [Problem(file, line, col, "", f"YAML syntax error: {what}")]
    except yaml.YAMLError as exc:
        return None, [Problem(file, 1, 1, "", f"YAML syntax error: {exc}")]
    if root is None:
        return None, []
    builder = _Builder(file)
    return builder.node(root, ""), builder.problems


class _Builder:
    """Converts PyYAML nodes once each (aliases share the result), collecting problems as it goes."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.problems: list[Problem] = []
        self._done: dict[int, Node] = {}
        self._active: set[int] = set()
        self._constructor = yaml.SafeLoader("")

    def _problem(self, node: yaml.Node, path: str, message: str) -> None:
        mark = node.start_mark
        self.problems.append(Problem(self.file, mark.line + 1, mark.column + 1, path, message))

    def node(self, node: yaml.Node, path: str) -> Node:
        """The converted tree of a PyYAML node; an alias yields the node already built for its anchor."""
        key = id(node)
        if key in self._done:
            return self._done[key]
        if key in self._active:
            self._problem(node, path, "an alias refers to a node that contains it")
            return ScalarNode(node.start_mark.line + 1, node.start_mark.column + 1, None, "")
        self._active.add(key)
        try:
            built = self._build(node, path)
        finally:
            self._active.discard(key)
        self._done[key] = built
        return built

    def _build(self, node: yaml.Node, path: str) -> Node:
        line, col = node.start_mark.line + 1, node.start_mark.column + 1
        if isinstance(node, yaml.nodes.MappingNode):
            return MapNode(line, col, self._entries(node, path), self.file)
        if isinstance(node, yaml.nodes.SequenceNode):
            items = tuple(self.node(n, f"{path}[{i}]") for i, n in enumerate(node.value))
            return SeqNode(line, col, items, self.file)
        return ScalarNode(line, col, self._scalar(node, path), str(node.value), self.file)

    def _scalar(self, node: yaml.Node, path: str) -> object:
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.constructor.ConstructorError as exc:
            self._problem(node, path, f"cannot read this value: {exc.problem}")
            return None

    def _entries(self, node: yaml.nodes.MappingNode, path: str) -> tuple[Entry, ...]:
        merged: dict[str, Entry] = {}
        own: dict[str, Entry] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                for entry in self._merge_sources(value_node, path):
                    merged.setdefault(entry.name, entry)
                continue
            if not isinstance(key_node, yaml.nodes.ScalarNode):
                self._problem(key_node, path, "a key must be a plain name, not a list or mapping")
                continue
            name = str(key_node.value)
            sub = f"{path}.{name}" if path else name
            key = ScalarNode(key_node.start_mark.line + 1, key_node.start_mark.column + 1, name, name, self.file)
            if name in own:
                first = own[name].key
                self._problem(key_node, sub, f"duplicate key '{name}' (first at {first.line}:{first.column})")
                continue
            own[name] = Entry(key, self.node(value_node, sub))
        for name in own:
            merged.pop(name, None)
        return (*merged.values(), *own.values())

    def _merge_sources(self, value: yaml.Node, path: str) -> list[Entry]:
        sources = value.value if isinstance(value, yaml.nodes.SequenceNode) else [value]
        out: list[Entry] = []
        for source in sources:
            built = self.node(source, path)
            if isinstance(built, MapNode):
                out.extend(built.entries)
            else:
                self._problem(source, path, "a merge key (<<) needs a mapping or a list of mappings")
        return out
