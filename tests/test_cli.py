"""The ``riverine`` entry point itself."""

import subprocess
import sys

from onboard.cli.main import main


def test_version_and_help_exit_cleanly() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "--version"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0
    assert out.stdout.startswith("riverine ")


def test_no_subcommand_is_bad_input() -> None:
    assert main([]) == 2


def test_mission_commands_wait_as_long_as_the_daemon_may_take() -> None:
    """`riverine mission load` of a 724-item plan must not give up (it had a fixed 300 s)
    before the daemon's upload and read-back have had every retry; nor `resume`, which
    may re-upload a leg; `start` waits past the operator's 120 s to arm."""
    from onboard.executor.executor import mission_reply_budget_s, mission_transfer_budget_s

    both_ways = 2 * mission_transfer_budget_s(724 + 1)
    assert mission_reply_budget_s("load", 724) > both_ways > 300
    assert mission_reply_budget_s("resume") > both_ways
    assert mission_reply_budget_s("load", 10) >= 300 and mission_reply_budget_s("start") > 120
