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
    from onboard.common.threads import run_to_exit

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


POLICY_SCRIPT = textwrap.dedent("""
    import asyncio, threading
    from onboard.common.threads import BoundedExecutorPolicy

    async def main() -> int:
        loop = asyncio.get_running_loop()
        loop.run_in_executor(None, threading.Event().wait)  # never returns
        # Work still flows while one thread is stuck:
        got = await asyncio.gather(*(loop.run_in_executor(None, pow, 2, k) for k in range(20)))
        assert got == [2 ** k for k in range(20)], got
        return 0

    asyncio.set_event_loop_policy(BoundedExecutorPolicy(grace_s=1.0))
    asyncio.run(main())
    print("asyncio.run returned")
""")


@pytest.mark.timeout(60)
def test_asyncio_run_with_the_policy_ends_despite_a_stuck_call() -> None:
    # What the test suite's event loops (conftest) and any asyncio.run get: before, a
    # test worker hung in teardown joining threads stuck in MAVSDK's send_command.
    out = subprocess.run([sys.executable, "-c", POLICY_SCRIPT], capture_output=True, text=True,
                         timeout=30, check=False)
    assert out.returncode == 0, out.stderr
    assert "asyncio.run returned" in out.stdout
    assert "still inside a call 1 s after its loop shut down" in out.stderr


def test_the_executor_hands_back_results_and_errors() -> None:
    from onboard.common.threads import BoundedExecutor

    ex = BoundedExecutor(max_workers=2, grace_s=1.0)
    futs = [ex.submit(divmod, 7, k) for k in (1, 2, 0)]
    assert futs[0].result(5) == (7, 0) and futs[1].result(5) == (3, 1)
    with pytest.raises(ZeroDivisionError):
        futs[2].result(5)
    ex.shutdown(wait=True)
    assert ex.live_threads() == []
    with pytest.raises(RuntimeError, match="after shutdown"):
        ex.submit(divmod, 1, 1)
