"""The daemon's process ends when the daemon does, even with a MAVSDK call never answered.

mavsdk.asyncio runs MAVSDK's blocking calls in the event loop's default executor, and
``asyncio.run`` joins those threads without a deadline: a daemon that had logged
"stopped" after SIGTERM during a mission transfer was found still running 47 minutes
later. A call that blocks for ever stands in for the unanswered MAVSDK call here (a
real one cannot be made to hang on demand).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import asyncio, sys, threading, time
    from onboard.daemon.app import run_to_exit

    async def main() -> int:
        loop = asyncio.get_running_loop()
        block = float(sys.argv[1])
        # What mavsdk.asyncio does with a blocking call:
        loop.run_in_executor(None, time.sleep if block >= 0 else threading.Event().wait,
                             *([block] if block >= 0 else []))
        await asyncio.sleep(0.1)
        return 3

    raise SystemExit(run_to_exit(main(), grace_s=1.0))
""")


@pytest.mark.timeout(60)
def test_a_call_that_never_returns_cannot_keep_the_process_alive() -> None:
    out = subprocess.run([sys.executable, "-c", SCRIPT, "-1"], capture_output=True, text=True,
                         timeout=30, check=False)
    assert out.returncode == 3, out.stderr  # the daemon's own exit code, not a kill
    assert "1 thread(s) still inside a MAVSDK call" in out.stderr


@pytest.mark.timeout(60)
def test_a_call_that_returns_within_the_grace_is_waited_for() -> None:
    out = subprocess.run([sys.executable, "-c", SCRIPT, "0.3"], capture_output=True, text=True,
                         timeout=30, check=False)
    assert out.returncode == 3, out.stderr
    assert "still inside" not in out.stderr
