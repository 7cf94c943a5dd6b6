"""Stop signals for asyncio programs that a busy loop or a chatty thread cannot lose.

``loop.add_signal_handler`` learns which signal arrived from a byte the C-level
handler writes into the loop's self-pipe. Every ``call_soon_threadsafe`` writes a
byte into the same pipe, and mavsdk.asyncio calls it for each message its threads
hand over. On Linux each one-byte write takes a whole socket buffer slot, so a few
hundred of them fill the pipe while the loop is busy for a moment. A SIGTERM that
arrives then is dropped ("Exception ignored when trying to write to the signal
wakeup fd: BlockingIOError"), and ``systemctl stop`` waits until it kills the daemon
with its recording open. Seen on a loaded two-core machine in 2 of 3 demo runs.

A Python-level handler (``signal.signal``) runs in the main thread whatever the pipe
holds: it hands the signal to the loop with ``call_soon_threadsafe``, which does not
need its own byte to get through (a full pipe is a readable one).
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable, Iterable
from types import FrameType
from typing import Any

Handler = Callable[[int, FrameType | None], Any] | int | None


def on_signals(loop: asyncio.AbstractEventLoop, signals: Iterable[int],
               callback: Callable[[str], object]) -> Callable[[], None]:
    """Call ``callback(name)`` in ``loop`` on each of ``signals`` ("SIGTERM"); returns the undo.

    Must be called from the main thread (as ``add_signal_handler``). The undo puts
    back the handlers that were there before.
    """
    def handler(signum: int, _frame: FrameType | None) -> None:
        loop.call_soon_threadsafe(callback, signal.Signals(signum).name)

    previous: dict[int, Handler] = {}
    for sig in signals:
        previous[sig] = signal.signal(sig, handler)

    def undo() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        previous.clear()

    return undo
