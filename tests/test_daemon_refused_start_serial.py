"""The daemon's refused-start test (test_daemon_refused_start.py) over the autopilot's
UART: ``[sim-serial]`` and ``[sitl-serial]`` (see test_executor_serial.py)."""

from __future__ import annotations

import pytest
from test_daemon_refused_start import (
    test_a_refused_mission_start_over_the_cli_leaves_the_boat_disarmed,
)

pytestmark = [pytest.mark.slow, pytest.mark.sitl, pytest.mark.serial]

__all__ = ["test_a_refused_mission_start_over_the_cli_leaves_the_boat_disarmed"]
