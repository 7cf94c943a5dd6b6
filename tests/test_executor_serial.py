"""The executor's acceptance tests that matter most, over the autopilot's UART.

The same tests as in test_executor_sim.py (imported: one definition), run on the serial
backends: ``[sim-serial]`` and ``[sitl-serial]``, the link opening a pty bridged byte
for byte to the simulator or a real SITL (executor_backend.py), through its own UART
relay, as on the boat. A file of their own, so that pytest-xdist runs them beside the
TCP file, not after it.
"""

from __future__ import annotations

import pytest
from test_executor_sim import (
    test_autopilot_reboot_resumes_from_the_right_line_with_rewind,
    test_executor_sigkill_and_restart_continues_the_same_mission_without_reupload,
    test_full_mission_to_completion,
    test_operator_override_stands_down_until_explicit_resume,
    test_pause_in_a_current_loiter_holds_hold_drifts_and_resume_continues,
)

pytestmark = [pytest.mark.slow, pytest.mark.sitl, pytest.mark.serial]

__all__ = [
    "test_autopilot_reboot_resumes_from_the_right_line_with_rewind",
    "test_executor_sigkill_and_restart_continues_the_same_mission_without_reupload",
    "test_full_mission_to_completion",
    "test_operator_override_stands_down_until_explicit_resume",
    "test_pause_in_a_current_loiter_holds_hold_drifts_and_resume_continues",
]
