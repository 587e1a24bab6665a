"""tests/docs: the documentation's examples and generated reference pages."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: a documentation example marked # slow (runs with EXO_HEAVY=1)")
