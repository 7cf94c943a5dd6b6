"""Shared fixtures: the project's copies of the real rivers, and the backend of ``sitl`` tests."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from onboard.common.threads import BoundedExecutorPolicy

# Every event loop the suite makes (pytest-asyncio's and asyncio.run's) gets a default
# executor whose shutdown waits 10 s at most: a MAVSDK call that never returns (a
# send_command to a simulator already stopped) hung a worker's teardown, and CI, for ever.
asyncio.set_event_loop_policy(BoundedExecutorPolicy(grace_s=10.0))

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

# Those marked ``serial`` as well run over a UART instead, as on the boat: the link opens
# a pty bridged to the same vehicle ([sim-serial], [sitl-serial]). The serial runs of
# TCP tests live in their own files (test_*_serial.py import the TCP file's tests), so
# that pytest-xdist (--dist loadfile) puts them on another worker.

def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if metafunc.definition.get_closest_marker("sitl") and "riverine_backend" in metafunc.fixturenames:
        kinds = ["sim", "sitl"]
        if metafunc.definition.get_closest_marker("serial"):
            kinds = ["sim-serial", "sitl-serial"]
        metafunc.parametrize("riverine_backend", kinds, indirect=True)


#: A bound on the wall time all SITL runs of one session may take (CI has two busy
#: cores); past it the remaining SITL runs skip, saying so. Measured: ~4-5 min in all.
SITL_SESSION_BUDGET_S = float(os.environ.get("RIVERINE_SITL_BUDGET_S", "900"))
_sitl_used_s = [0.0]


@pytest.fixture(autouse=True)
def riverine_backend(request: pytest.FixtureRequest) -> Iterator[str]:
    import executor_backend

    kind = str(getattr(request, "param", "sim"))
    sitl = kind.startswith("sitl")
    if sitl:
        reason = executor_backend.sitl_skip_reason()
        if reason is not None:
            pytest.skip(reason)
        if _sitl_used_s[0] > SITL_SESSION_BUDGET_S:
            pytest.skip(f"SITL runs took {_sitl_used_s[0]:.0f} s, over RIVERINE_SITL_BUDGET_S="
                        f"{SITL_SESSION_BUDGET_S:g}; raise it to run the rest")
    executor_backend.BACKEND_KIND = kind
    with contextlib.ExitStack() as stack:
        if sitl and executor_backend.SITL_URL:
            # One SITL the user started serves every test in turn (pytest-xdist's
            # workers included): a test holds it alone, as a boat has one crew.
            stack.enter_context(_exclusive(executor_backend.SITL_URL))
        t0 = time.monotonic()
        try:
            yield kind
        finally:
            executor_backend.BACKEND_KIND = "sim"
            if sitl:
                _sitl_used_s[0] += time.monotonic() - t0


@contextlib.contextmanager
def _exclusive(url: str) -> Iterator[None]:
    name = "".join(c if c.isalnum() else "_" for c in url)
    with open(Path(tempfile.gettempdir()) / f"riverine-sitl-{name}.lock", "wb") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# -- the longest files first -----------------------------------------------------------
# pytest-xdist keeps a file on one worker (--dist loadfile) and, with
# --no-loadscope-reorder, hands files out in this order: started last, the longest
# file would run alone on one worker at the end. Measured test times, longest first.
LONGEST_FIRST = ("test_executor_sim.py", "test_executor_serial.py", "test_survey_corrections_sim.py",
                 "test_legs_e2e.py", "test_sim_pymavlink.py", "test_daemon_mission_e2e.py",
                 "test_executor_reattach.py", "test_daemon_disk_full.py", "test_daemon_demo.py",
                 "test_live_view.py", "test_sim_mavsdk.py", "test_planner_current_sim.py", "test_planner_current_sitl.py",
                 "test_bad_input_boat_config.py", "test_vehicle_uart.py", "test_over_ssh.py",
                 "test_recorder_durability.py", "test_recorder_compact.py",
                 "test_daemon_control_starve.py", "test_planner_current_order.py",
                 "test_recorder_link_rates.py", "test_sim_faults.py", "test_survey_report.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
