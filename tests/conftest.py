"""Shared fixtures: the project's copies of the real rivers."""

from __future__ import annotations

from pathlib import Path

import pytest

RIVERS_DIR = Path(__file__).parent / "data" / "rivers"
RIVERS = ("roanoke_river_va", "neckar_heidelberg_de", "rhine_ketsch_mannheim_de",
          "thames_london_uk", "vistula_warsaw_pl")


@pytest.fixture
def rivers_dir() -> Path:
    return RIVERS_DIR
