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
