"""YAML loading that keeps the 1-based line and column of every key and value, and reports duplicate keys.

PyYAML's parser gives events with marks; this module turns them, in one pass, into a small immutable tree the
parser walks. Scalars are constructed with YAML 1.1 safe rules (so `0660` unquoted is the integer 432), but
mapping keys are kept as their source text, so a field named `on` or `no` stays a name instead of becoming a
boolean. Every node remembers the file it was read from, so a tree that mixes a map with a device profile still
locates each problem in the right file.

Whatever the text, reading it never raises: bad values, unknown tags (`!!python/object` is refused, never
constructed), nesting deeper than MAX_DEPTH and aliases that expand beyond MAX_ALIAS_NODES are located problems.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import yaml
import yaml.composer
import yaml.constructor
import yaml.nodes
import yaml.reader
import yaml.scanner

from gatewayd.errors import Problem

# Deeper than any real map (devices.D.segments.S.fields.F.from is 6); bounds every recursive walk of the tree.
MAX_DEPTH = 64
MAX_NUMBER_TEXT = 64  # characters of an int or float scalar: beyond any 64-bit value, written any way
MAX_FLOW_DEPTH = 2 * MAX_DEPTH  # flow collections open at once, bounded in PyYAML's scanner (quadratic in it)
# What aliases may add to the tree, counted in nodes: anchors reused for defaults stay far below it, while
# "billion laughs" (ten aliases of ten aliases of ...) reaches it after a few levels and is refused.
MAX_ALIAS_NODES = 200_000

_YAML_TAG = "tag:yaml.org,2002:"
_MERGE_TAG = f"{_YAML_TAG}merge"
_STR = f"{_YAML_TAG}str"
_TIMESTAMP = f"{_YAML_TAG}timestamp"
_NOT_VALUES = (_MERGE_TAG, f"{_YAML_TAG}value")  # resolved from a plain `<<` or `=`: only text as a value
_SCALAR_KINDS = {
    f"{_YAML_TAG}null": "null",
    f"{_YAML_TAG}bool": "a boolean (true/false, yes/no, on/off)",
    f"{_YAML_TAG}int": "an integer",
    f"{_YAML_TAG}float": "a number",
    f"{_YAML_TAG}binary": "base64 binary data",
    _TIMESTAMP: "a date",
    _STR: "text",
}
_NUMBERS = frozenset({f"{_YAML_TAG}int", f"{_YAML_TAG}float"})
_SCALAR_CONSTRUCTORS: dict[str, Callable[[yaml.SafeLoader, yaml.ScalarNode], object]] = {
    tag: yaml.SafeLoader.yaml_constructors[tag] for tag in _SCALAR_KINDS
}
_MAPPING_TAGS = frozenset({f"{_YAML_TAG}map", f"{_YAML_TAG}set"})
_SEQUENCE_TAGS = frozenset({f"{_YAML_TAG}seq", f"{_YAML_TAG}omap", f"{_YAML_TAG}pairs"})
_TAGS_HINT = "a map may use only YAML's standard tags: !!str, !!int, !!float, !!bool, !!null, !!timestamp, !!binary"
_KEY_NOT_NAME = "a key must be a plain name, not a list or mapping"
_MERGE_NOT_MAP = "a merge key (<<) needs a mapping or a list of mappings"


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
    _index: dict[str, Entry] | None = field(default=None, repr=False)

    def entry(self, key: str) -> Entry | None:
        """The entry of `key` (the first, if a built tree repeats one), or None; an index makes it O(1)."""
        if self._index is None:
            index: dict[str, Entry] = {}
            for e in self.entries:
                index.setdefault(e.name, e)
            object.__setattr__(self, "_index", index)
            return index.get(key)
        return self._index.get(key)


Node = ScalarNode | SeqNode | MapNode
_MERGE = ScalarNode(0, 0, None, "<<")  # what _Composer._key returns for a merge key (compared by identity)


def compose(text: str, file: str) -> tuple[Node | None, list[Problem]]:
    """The document's tree (None when empty or unparsable) and the problems found while reading it."""
    try:
        composer = _Composer(text, file)
    except yaml.reader.ReaderError as exc:  # a character YAML forbids anywhere, such as a NUL byte
        line, col = _position(text, exc.position)
        what = f"unacceptable character #x{exc.character:04x}: {exc.reason}"
        return None, [Problem(file, line, col, "", f"YAML syntax error: {what}")]
    try:
        return composer.document(), composer.problems
    except _SyntaxProblem as exc:
        return None, [Problem(file, exc.at[0], exc.at[1], "", f"YAML syntax error: {exc.what}")]
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)
        what = ", ".join(part for part in (exc.context, exc.problem) if part) or "cannot parse"
        return None, [Problem(file, line, col, "", f"YAML syntax error: {what}")]
    except yaml.YAMLError as exc:
        return None, [Problem(file, 1, 1, "", f"YAML syntax error: {exc}")]
    finally:
        composer.dispose()


def _position(text: str, index: int) -> tuple[int, int]:
    """The 1-based line and column of a character index."""
    return text.count("\n", 0, index) + 1, index - (text.rfind("\n", 0, index) + 1) + 1


def _at(event: yaml.Event) -> tuple[int, int]:
    """An event's 1-based line and column."""
    mark = event.start_mark
    return (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose scanner refuses a flow collection ([ or {) opened beyond MAX_FLOW_DEPTH: the scanner
    re-checks every open flow level for each token, so a few thousand `[` would cost seconds (a 2 MiB file of
    them, hours) before the composer's own depth bound could say anything."""

    def fetch_flow_collection_start(self, TokenClass: Any) -> None:
        if self.flow_level >= MAX_FLOW_DEPTH:
            raise yaml.scanner.ScannerError(None, None, f"more than {MAX_FLOW_DEPTH} flow collections ([ or {{) "
                                            "open here", self.get_mark())
        super().fetch_flow_collection_start(TokenClass)


class _SyntaxProblem(Exception):
    """An error of the document's structure (what PyYAML's composer raises), which stops reading."""

    def __init__(self, at: tuple[int, int], what: str) -> None:
        super().__init__(what)
        self.at = at
        self.what = what


@dataclass(slots=True)
class _Anchor:
    """An anchor seen so far: where it is, and once built its node, size (nodes, aliases expanded) and height."""

    at: tuple[int, int]
    node: Node | None = None
    size: int = 0
    height: int = 0


class _Composer:
    """PyYAML's events straight into the marked tree, in one pass, without PyYAML's own node tree.

    Mirrors `yaml.composer.Composer` (the same errors for undefined aliases, duplicate anchors and a second
    document) and adds the bounds a hostile map needs: nesting depth, alias expansion, and safe tags only.
    Values are constructed by SafeLoader's own functions; mapping keys never are.
    """

    def __init__(self, text: str, file: str) -> None:
        loader = _BoundedLoader(text)  # ReaderError here for a character YAML forbids
        self._loader = loader
        # PyYAML's stubs leave the parser untyped; these are its event interface, typed.
        self._get: Callable[[], yaml.Event] = loader.get_event
        self._peek: Callable[[], yaml.Event] = loader.peek_event
        self._resolve: Callable[[type[yaml.Node], str, tuple[bool, bool]], str] = loader.resolve
        self.file = file
        self.problems: list[Problem] = []
        self._anchors: dict[str, _Anchor] = {}
        self._refused: set[str] = set()  # anchors inside skipped (too deep, unusable) parts
        self._nodes = 0  # nodes built so far, each alias counted as the size of what it stands for
        self._expanded = 0  # of which reached through aliases
        self._mute = 0  # > 0 while reading a value that is dropped anyway (a duplicate key's)

    def dispose(self) -> None:
        """Drop the parser's state (it holds the text)."""
        self._loader.dispose()

    def _problem(self, at: tuple[int, int], path: str, message: str, hint: str | None = None) -> None:
        if not self._mute:
            self.problems.append(Problem(self.file, at[0], at[1], path, message, hint))

    def _null(self, at: tuple[int, int]) -> ScalarNode:
        return ScalarNode(at[0], at[1], None, "", self.file)

    def document(self) -> Node | None:
        """The single document's tree; a second document is the error PyYAML's composer raises."""
        self._get()  # STREAM-START
        root: Node | None = None
        if not isinstance(self._peek(), yaml.StreamEndEvent):
            self._get()  # DOCUMENT-START
            root, _ = self._node("", 0)
            self._get()  # DOCUMENT-END
        if not isinstance(self._peek(), yaml.StreamEndEvent):
            second = _at(self._get())
            raise _SyntaxProblem(second, "expected a single document in the stream, but found another document")
        self._get()  # STREAM-END
        return root

    def _node(self, path: str, depth: int, merge: bool = False) -> tuple[Node, int]:
        """The next node and its height (0 for a scalar); `depth` counts the collections around it."""
        event = self._peek()
        if isinstance(event, yaml.AliasEvent):
            self._get()
            return self._alias(event, path, depth)
        assert isinstance(event, yaml.ScalarEvent | yaml.CollectionStartEvent)  # the parser's grammar
        self._new_anchor(event)
        if isinstance(event, yaml.ScalarEvent):
            self._get()
            node = self._scalar(event, path)
            if event.anchor is not None:
                self._anchors[event.anchor] = _Anchor(_at(event), node, 1, 0)
            return node, 0
        return self._collection(event, path, depth, merge)

    def _collection(self, event: yaml.CollectionStartEvent, path: str, depth: int, merge: bool) -> tuple[Node, int]:
        if depth >= MAX_DEPTH:
            self._problem(_at(event), path, f"the map nests deeper than {MAX_DEPTH} levels here")
            self._skip()
            return self._null(_at(event)), 0
        before = self._nodes
        anchor = event.anchor
        if anchor is not None:
            self._anchors[anchor] = _Anchor(_at(event))
        if isinstance(event, yaml.MappingStartEvent):
            node, height = self._mapping(path, depth)
        else:
            node, height = self._sequence(path, depth, merge)
        if anchor is not None:
            self._anchors[anchor] = _Anchor(_at(event), node, self._nodes - before, height)
        return node, height

    def _new_anchor(self, event: yaml.ScalarEvent | yaml.CollectionStartEvent) -> None:
        """PyYAML's error for an anchor defined twice."""
        anchor = event.anchor
        if anchor is not None and (anchor in self._anchors or anchor in self._refused):
            raise _SyntaxProblem(_at(event), f"found duplicate anchor {anchor!r}; first occurrence, second occurrence")

    def _alias(self, event: yaml.AliasEvent, path: str, depth: int) -> tuple[Node, int]:
        """The node an alias stands for, unless it contains the alias, nests too deep or expands too much."""
        found = self._anchor(event)
        if found is None:
            return self._null(_at(event)), 0
        if found.node is None:
            self._problem(found.at, path, "an alias refers to a node that contains it")
            return self._null(found.at), 0
        if depth + found.height > MAX_DEPTH:
            self._problem(_at(event), path, f"this alias nests the map deeper than {MAX_DEPTH} levels")
            return self._null(_at(event)), 0
        self._nodes += found.size
        self._expanded += found.size
        if self._expanded > MAX_ALIAS_NODES:
            if self._expanded - found.size <= MAX_ALIAS_NODES:  # reported once, at the alias that crosses it
                self._problem(
                    _at(event),
                    path,
                    f"aliases expand the map by more than {MAX_ALIAS_NODES} nodes",
                    "an alias bomb? aliases of aliases multiply; write the repeated part out or alias less",
                )
            return self._null(_at(event)), 0
        return found.node, found.height

    def _anchor(self, event: yaml.AliasEvent) -> _Anchor | None:
        """The anchor an alias names; None if it was inside a skipped part; undefined is a syntax error."""
        anchor = str(event.anchor)
        found = self._anchors.get(anchor)
        if found is None and anchor not in self._refused:
            raise _SyntaxProblem(_at(event), f"found undefined alias {anchor!r}")
        return found

    def _skip(self) -> None:
        """Consume one node's events unbuilt; anchors inside it are refused, so aliases to them stay quiet."""
        level = 0
        while True:
            event = self._get()
            if isinstance(event, yaml.ScalarEvent | yaml.CollectionStartEvent) and event.anchor:
                self._refused.add(event.anchor)
            if isinstance(event, yaml.CollectionStartEvent):
                level += 1
            elif isinstance(event, yaml.CollectionEndEvent):
                level -= 1
            if level == 0:
                return

    def _scalar(self, event: yaml.ScalarEvent, path: str) -> ScalarNode:
        self._nodes += 1
        line, col = _at(event)
        return ScalarNode(line, col, self._value(event, path), str(event.value), self.file)

    def _value(self, event: yaml.ScalarEvent, path: str) -> object:
        """A scalar's value under YAML 1.1's safe schema; an unknown tag or unreadable value is a problem, None."""
        text = str(event.value)
        explicit = event.tag not in (None, "!")
        tag = str(event.tag) if explicit else self._resolve(yaml.ScalarNode, text, event.implicit)
        if not explicit and tag in _NOT_VALUES:
            tag = _STR
        construct = _SCALAR_CONSTRUCTORS.get(tag)
        if construct is None:
            self._bad_tag(_at(event), path, tag, "a single value")
            return None
        if tag in _NUMBERS and len(text) > MAX_NUMBER_TEXT:
            # Before building it: a hex or binary literal has no digit limit in Python, and a 5000-digit one
            # costs time and makes every message that shows it unreadable.
            self._problem(_at(event), path, f"a number of {len(text)} characters is no setting of any device",
                          f"at most {MAX_NUMBER_TEXT}")
            return None
        try:
            return construct(self._loader, yaml.ScalarNode(tag, text, None, None, event.style))
        except yaml.constructor.ConstructorError as exc:
            self._problem(_at(event), path, f"cannot read this value: {exc.problem}")
        except (ValueError, LookupError, AttributeError, TypeError, OverflowError) as exc:
            # SafeConstructor's own failures: int('ZZ', 16), bool_values['maybe'], date(2024, 2, 30), ...
            shown = text if len(text) <= 40 else f"{text[:37]}..."
            reason = str(exc)  # datetime's own are short and plain ("day is out of range for month")
            why = f": {reason}" if tag == _TIMESTAMP and isinstance(exc, ValueError) and len(reason) <= 40 else ""
            hint = None if explicit else "quote it if it is text" + (f': "{text}"' if shown == text else "")
            self._problem(_at(event), path, f"cannot read '{shown}' as {_SCALAR_KINDS[tag]}{why}", hint)
        return None

    def _bad_tag(self, at: tuple[int, int], path: str, tag: str, what: str) -> None:
        shown = f"!!{tag[len(_YAML_TAG) :]}" if tag.startswith(_YAML_TAG) else tag
        if tag in _SCALAR_KINDS or tag in _MAPPING_TAGS or tag in _SEQUENCE_TAGS:
            self._problem(at, path, f"the tag '{shown}' does not fit {what}")
        else:
            self._problem(at, path, f"unknown tag '{shown}'", _TAGS_HINT)

    def _check_tag(self, event: yaml.CollectionStartEvent, path: str, allowed: frozenset[str], what: str) -> None:
        if event.tag not in (None, "!") and event.tag not in allowed:
            self._bad_tag(_at(event), path, str(event.tag), what)

    def _sequence(self, path: str, depth: int, merge: bool = False) -> tuple[Node, int]:
        """A list; the items of a merge key's list keep the mapping's path, as they always have."""
        start = self._get()
        assert isinstance(start, yaml.SequenceStartEvent)
        self._check_tag(start, path, _SEQUENCE_TAGS, "a list")
        self._nodes += 1
        items: list[Node] = []
        height = 0
        while not isinstance(self._peek(), yaml.SequenceEndEvent):
            item, item_height = self._node(path if merge else f"{path}[{len(items)}]", depth + 1)
            items.append(item)
            height = max(height, item_height)
        self._get()
        line, col = _at(start)
        return SeqNode(line, col, tuple(items), self.file), height + 1

    def _mapping(self, path: str, depth: int) -> tuple[Node, int]:
        """A mapping in source order: merge keys applied (own keys win), duplicates reported at the second."""
        start = self._get()
        assert isinstance(start, yaml.MappingStartEvent)
        self._check_tag(start, path, _MAPPING_TAGS, "a mapping")
        self._nodes += 1
        merged: dict[str, Entry] = {}
        own: dict[str, Entry] = {}
        height = 0
        while not isinstance(self._peek(), yaml.MappingEndEvent):
            key = self._key(path)
            if key is None:  # a list or mapping as a key: reported; its value is not read either
                self._skip()
                continue
            if key is _MERGE:
                sources, value_height = self._merge_sources(path, depth)
                for entry in sources:
                    merged.setdefault(entry.name, entry)
            else:
                value_height = self._entry(own, key, path, depth)
            height = max(height, value_height)
        self._get()
        for name in own:
            merged.pop(name, None)
        line, col = _at(start)
        return MapNode(line, col, (*merged.values(), *own.values()), self.file), height + 1

    def _entry(self, own: dict[str, Entry], key: ScalarNode, path: str, depth: int) -> int:
        """Read one key's value into `own` (a duplicate is reported and its value dropped); its height."""
        name = key.text
        sub = f"{path}.{name}" if path else name
        if name not in own:
            value, height = self._node(sub, depth + 1)
            own[name] = Entry(key, value)
            return height
        first = own[name].key
        self._problem((key.line, key.column), sub, f"duplicate key '{name}' (first at {first.line}:{first.column})")
        self._mute += 1
        try:
            return self._node(sub, depth + 1)[1]
        finally:
            self._mute -= 1

    def _key(self, path: str) -> ScalarNode | None:
        """A mapping key as its text, never constructed; `_MERGE` for `<<`; None (reported) for a collection."""
        event = self._peek()
        if isinstance(event, yaml.AliasEvent):
            self._get()
            found = self._anchor(event)
            if found is None or not isinstance(found.node, ScalarNode):
                if found is not None:
                    self._problem(found.at, path, _KEY_NOT_NAME)
                return None
            self._nodes += 1
            return ScalarNode(found.node.line, found.node.column, found.node.text, found.node.text, self.file)
        if not isinstance(event, yaml.ScalarEvent):
            self._problem(_at(event), path, _KEY_NOT_NAME)
            self._skip()
            return None
        self._get()
        self._new_anchor(event)
        explicit = event.tag not in (None, "!")
        tag = str(event.tag) if explicit else self._resolve(yaml.ScalarNode, str(event.value), event.implicit)
        if tag == _MERGE_TAG:
            return _MERGE
        if explicit and tag not in _SCALAR_KINDS:
            self._bad_tag(_at(event), path, tag, "a key")
        name = str(event.value)
        self._nodes += 1
        line, col = _at(event)
        key = ScalarNode(line, col, name, name, self.file)
        if event.anchor is not None:  # an anchored key aliased as a value is read as a value
            self._mute += 1
            try:
                value = self._value(event, path)
            finally:
                self._mute -= 1
            self._anchors[event.anchor] = _Anchor((line, col), replace(key, value=value), 1, 0)
        return key

    def _merge_sources(self, path: str, depth: int) -> tuple[list[Entry], int]:
        """The entries a merge key brings: from a mapping, or from each mapping of a list, in order."""
        value, height = self._node(path, depth + 1, merge=True)
        sources = value.items if isinstance(value, SeqNode) else (value,)
        entries: list[Entry] = []
        for source in sources:
            if isinstance(source, MapNode):
                entries.extend(source.entries)
            else:
                self._problem((source.line, source.column), path, _MERGE_NOT_MAP)
        return entries, height
