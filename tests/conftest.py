"""Shared fixtures: the project's copies of the real rivers, and the backend of ``sitl`` tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

RIVERS_DIR = Path(__file__).parent / "data" / "rivers"
RIVERS = ("roanoke_river_va", "neckar_heidelberg_de", "rhine_ketsch_mannheim_de",
          "thames_london_uk", "vistula_warsaw_pl")


@pytest.fixture
def rivers_dir() -> Path:
    return RIVERS_DIR


# -- one suite, two backends ---------------------------------------------------------
# Every test marked ``sitl`` runs twice: on the simulator and on a real ArduPilot
# Rover SITL (a fresh one per test, see executor_backend.py); without a SITL the
# second run skips, saying how to point the suite at one.

def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if metafunc.definition.get_closest_marker("sitl") and "riverine_backend" in metafunc.fixturenames:
        metafunc.parametrize("riverine_backend", ["sim", "sitl"], indirect=True)


@pytest.fixture(autouse=True)
def riverine_backend(request: pytest.FixtureRequest) -> Iterator[str]:
    import executor_backend

    kind = str(getattr(request, "param", "sim"))
    if kind == "sitl":
        reason = executor_backend.sitl_skip_reason()
        if reason is not None:
            pytest.skip(reason)
    executor_backend.BACKEND_KIND = kind
    try:
        yield kind
    finally:
        executor_backend.BACKEND_KIND = "sim"
