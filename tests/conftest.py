"""Suite-wide fixtures: logging configuration (the one process-global) is reset around every test."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from gatewayd import logs


@pytest.fixture(autouse=True)
def _reset_logging() -> Iterator[None]:
    logs.reset()
    yield
    logs.reset()
