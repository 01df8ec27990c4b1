"""Where device profiles come from: shipped in `gatewayd/profiles/`, or the user's in `profiles.d/` by the map.

A profile is a file `NAME.yaml`; its name is the file's stem. A user profile shadows a shipped one of the same
name. Messages name a shipped profile by a path that opens from where the command runs: relative to the working
directory when the package is below it (`gatewayd/profiles/NAME.yaml` in a checkout), else absolute (an installed
package); a user profile by the map's path as given plus `profiles.d/NAME.yaml`.
This module reads files; what a profile means is `gatewayd.config.expand`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from gatewayd.config.source import read_text
from gatewayd.config.yamlmarks import Node, compose
from gatewayd.errors import Problem

SHIPPED_DIR = Path(__file__).resolve().parent.parent / "profiles"
USER_DIR = "profiles.d"
SUFFIX = ".yaml"


@dataclass(frozen=True, slots=True)
class ProfileFile:
    """One profile file: its name, where it is read from, how messages name it, and what it shadows."""

    name: str
    path: Path
    file: str
    shipped: bool
    shadows: ProfileFile | None = None


@dataclass(frozen=True, slots=True)
class LoadedProfile:
    """A profile's YAML tree (None when empty or unreadable) and the problems met reading it."""

    source: ProfileFile
    root: Node | None
    problems: tuple[Problem, ...]


@dataclass(frozen=True, slots=True)
class Folder:
    """A directory searched for profiles, and how messages name it."""

    path: Path
    shown: str
    shipped: bool


@dataclass
class ProfileLibrary:
    """The profiles a map can use, first folder first; files are read once, when first asked for."""

    folders: Sequence[Folder]
    _loaded: dict[str, LoadedProfile | None] = field(default_factory=dict)

    @classmethod
    def for_map(cls, map_file: str) -> ProfileLibrary:
        """`profiles.d/` next to the map (named as the map's path was given), then the shipped profiles."""
        user = os.path.join(os.path.dirname(map_file), USER_DIR)
        return cls((Folder(Path(user), user, False), shipped_folder()))

    def files(self) -> list[ProfileFile]:
        """Every profile this library offers, by name; a user profile notes the shipped one it shadows."""
        found: dict[str, list[ProfileFile]] = {}
        for folder in self.folders:
            for path in _yaml_files(folder.path):
                shown = f"{folder.shown}/{path.name}" if folder.shown else path.name
                found.setdefault(path.stem, []).append(ProfileFile(path.stem, path, shown, folder.shipped))
        out = []
        for name in sorted(found):
            first, *hidden = found[name]
            out.append(ProfileFile(first.name, first.path, first.file, first.shipped, hidden[0] if hidden else None))
        return out

    def names(self) -> list[str]:
        """The names `profile:` may take."""
        return [f.name for f in self.files()]

    def find(self, name: str) -> ProfileFile | None:
        """The file a `profile: NAME` means, or None."""
        return next((f for f in self.files() if f.name == name), None)

    def load(self, name: str) -> LoadedProfile | None:
        """The profile's YAML tree and reading problems; None if there is no such profile."""
        if name not in self._loaded:
            source = self.find(name)
            self._loaded[name] = None if source is None else _read(source)
        return self._loaded[name]

    def searched(self) -> str:
        """Where profiles are looked for, for messages."""
        return ", ".join(f"{f.shown}/" for f in self.folders)


def shipped_folder() -> Folder:
    """The profiles that ship in the package, named by a path that opens from the working directory."""
    return Folder(SHIPPED_DIR, shipped_shown(), True)


def shipped_shown(cwd: Path | None = None) -> str:
    """The shipped folder as messages name it: relative to `cwd` (default: the working directory) when it is
    below it, else absolute, so a technician can open the file a warning names."""
    try:
        base = (cwd or Path.cwd()).resolve()
    except OSError:  # the working directory was removed
        return str(SHIPPED_DIR)
    return str(SHIPPED_DIR.relative_to(base)) if SHIPPED_DIR.is_relative_to(base) else str(SHIPPED_DIR)


def _yaml_files(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if p.suffix == SUFFIX and p.is_file())
    except OSError:
        return []


def _read(source: ProfileFile) -> LoadedProfile:
    text = read_text(str(source.path), "profile")
    if isinstance(text, Problem):
        return LoadedProfile(source, None, (replace(text, file=source.file),))
    root, problems = compose(text, source.file)
    return LoadedProfile(source, root, tuple(_hinted(p, text) for p in problems))


def _hinted(problem: Problem, text: str) -> Problem:
    """A YAML syntax error on a line with an unquoted `${...}` gets the likely cause as its hint."""
    lines = text.splitlines()
    line = lines[problem.line - 1] if 0 < problem.line <= len(lines) else ""
    if problem.message.startswith("YAML syntax error") and "${" in line and problem.hint is None:
        return replace(problem, hint='inside {...} a parameter reference must be quoted: "${name}"')
    return problem
