"""How the problems of a device that uses a profile are told: in whichever file they are, naming the device.

A profile device is parsed from nodes of two files: the profile (its segments, defaults and parameter
declarations) and the map (the device's own keys, parameter values and overrides). A problem at a profile
node is located in the profile file, its key path is relative to the profile, and it names the device
(`(via devices.io1)`); it sorts with the map's problems at the device's `profile:` key. A problem at a map
node stays in the map, and a path the parser built inside the profile is moved to where the map wrote it
(`segments.S.fields.F...` of an override becomes `devices.D.overrides.S.F...`).
"""

from __future__ import annotations

from dataclasses import replace

from gatewayd.config.reading import Report
from gatewayd.config.yamlmarks import Node
from gatewayd.errors import Problem


class DeviceScope(Report):
    """A Report for one profile device, recording into the map's Report."""

    def __init__(self, parent: Report, via: str, profile_file: str, anchor: Node) -> None:
        super().__init__(parent.file)
        self.parent = parent
        self.via = via
        self.profile_file = profile_file
        self.anchor = anchor
        self._moves: list[tuple[str, str]] = []
        self._errors = 0

    def move(self, inside: str, written: str) -> None:
        """Problems at map nodes whose path starts with `inside` are shown under `written` instead."""
        self._moves.append((inside, written))
        self._moves.sort(key=lambda m: len(m[0]), reverse=True)

    def add(self, problem: Problem, order: tuple[int, ...] | None = None) -> None:
        if problem.file == self.profile_file:
            problem = replace(problem, path=self._relative(problem.path), via=self.via)
            order = (self.anchor.line, self.anchor.column, problem.line, problem.column)
        else:
            problem = replace(problem, path=self._moved(problem.path))
        self._errors += not problem.warning
        self.parent.add(problem, order)

    def where(self, at: Node) -> str:
        file = at.file or self.file
        return f"{at.line}:{at.column}" if file == self.profile_file else f"{file}:{at.line}:{at.column}"

    @property
    def has_errors(self) -> bool:
        """True if this device recorded an error (the map's Report may hold others)."""
        return self._errors > 0

    def _relative(self, path: str) -> str:
        if path == self.via:
            return ""
        return path[len(self.via) + 1 :] if path.startswith(self.via + ".") else path

    def _moved(self, path: str) -> str:
        for inside, written in self._moves:
            if path == inside or path.startswith(inside + "."):
                return written + path[len(inside) :]
        return path
