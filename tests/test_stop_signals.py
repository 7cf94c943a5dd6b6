"""SIGTERM reaches a busy asyncio program whose threads keep waking its loop.

mavsdk.asyncio hands every message from MAVSDK's threads to the loop with
``call_soon_threadsafe``; each call writes a byte into the loop's self-pipe, and on
Linux a few hundred fill it while the loop is busy for a moment. ``add_signal_handler``
learns of a signal only through that pipe, so a SIGTERM arriving then was dropped and
the daemon kept running (seen in 2 of 3 demo runs on a loaded machine; systemd would
have killed it, recording open). The program here is the daemon's situation reduced to
its parts, in a process of its own so that the signal goes to it alone.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

PROGRAM = textwrap.dedent("""
    import asyncio, os, signal, threading, time
    from onboard.common.signals import on_signals

    async def main() -> None:
        loop = asyncio.get_running_loop()
        got: list[str] = []
        stopped = asyncio.Event()
        def stop(name: str) -> None:
            got.append(name)
            stopped.set()
        undo = on_signals(loop, (signal.SIGTERM, signal.SIGINT), stop)
        done = False
        def chatter() -> None:  # MAVSDK's threads, handing messages over
            while not done:
                loop.call_soon_threadsafe(lambda: None)
                time.sleep(0.0005)
        threading.Thread(target=chatter, daemon=True).start()
        await asyncio.sleep(0.2)
        time.sleep(1.0)  # the loop is busy; meanwhile the self-pipe fills
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)
        try:
            await asyncio.wait_for(stopped.wait(), 20)
        finally:
            done = True
        undo()
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
        print(",".join(got))

    asyncio.run(main())
""")


@pytest.mark.timeout(60)
def test_sigterm_is_not_lost_when_the_loop_is_flooded() -> None:
    out = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True,
                         timeout=50, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "SIGTERM", (out.stdout, out.stderr[-2000:])
