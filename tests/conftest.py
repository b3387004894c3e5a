"""Shared fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "sim_fixtures"
MAPS = FIXTURES / "maps"


@pytest.fixture
def maps_dir() -> Path:
    return MAPS
