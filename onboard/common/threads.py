"""A default executor for event loops that run MAVSDK: its shutdown waits a bounded time.

mavsdk.asyncio runs MAVSDK's blocking calls (``send_command``, mission transfers,
``component_ids``) in the loop's default executor. Some of those calls never return
once the autopilot or the connection is gone. ``asyncio.run`` (and any
``asyncio.Runner``) joins that executor's threads at the end with no deadline, and
``concurrent.futures.ThreadPoolExecutor`` joins them again at interpreter exit: one
stuck call then keeps a process alive for ever (a daemon that had logged "stopped"
stayed up 47 minutes after SIGTERM; a test worker hung in teardown).

:class:`BoundedExecutor` runs each call on a daemon thread and its
``shutdown(wait=True)`` waits at most ``grace_s``, then logs where the threads still
running are stuck and returns. What is left is a thread inside a C call holding
nothing of ours; :meth:`BoundedExecutor.live_threads` tells a caller that must exit
hard (``os._exit``) whether to.
"""

from __future__ import annotations

import asyncio
import logging
import os
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable, Coroutine
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")

#: How long a shutdown waits for calls still running.
SHUTDOWN_GRACE_S = 5.0
#: At most this many threads (as ThreadPoolExecutor's default on a 4-core Pi).
MAX_WORKERS = 8
THREAD_PREFIX = "riverine-io"

_Work = tuple[Future[Any], Callable[..., Any], tuple[Any, ...], dict[str, Any]]


class BoundedExecutor(ThreadPoolExecutor):
    """An executor of daemon threads whose ``shutdown(wait=True)`` waits ``grace_s`` at most.

    A ``ThreadPoolExecutor`` only because asyncio's ``set_default_executor`` takes no
    other kind (Python 3.11): ``submit`` and ``shutdown`` are its own, and none of the
    base class's threads (joined at interpreter exit) is ever started."""

    def __init__(self, max_workers: int = MAX_WORKERS, grace_s: float = SHUTDOWN_GRACE_S,
                 name: str = THREAD_PREFIX) -> None:
        super().__init__(max_workers, thread_name_prefix=name)
        self.max_workers = max_workers
        self.grace_s = grace_s
        self.name = name
        self._work: queue.SimpleQueue[_Work | None] = queue.SimpleQueue()
        self._guard = threading.Lock()
        self._idle = threading.Semaphore(0)  # one token per thread waiting for work
        self._workers: list[threading.Thread] = []
        self._closed = False

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        with self._guard:
            if self._closed:
                raise RuntimeError("cannot schedule new futures after shutdown")
            fut: Future[T] = Future()
            self._work.put((fut, fn, args, kwargs))
            if not self._idle.acquire(blocking=False) and len(self._workers) < self.max_workers:
                th = threading.Thread(target=self._worker, daemon=True,
                                      name=f"{self.name}_{len(self._workers)}")
                self._workers.append(th)
                th.start()
            return fut

    def _worker(self) -> None:
        while True:
            item = self._work.get()
            if item is None:
                self._work.put(None)  # wake the next one too
                return
            fut, fn, args, kwargs = item
            if fut.set_running_or_notify_cancel():
                try:
                    fut.set_result(fn(*args, **kwargs))
                except BaseException as err:  # handed to the awaiting coroutine
                    fut.set_exception(err)
            del item, fut, fn, args, kwargs
            self._idle.release()

    def live_threads(self) -> list[threading.Thread]:
        """Its threads still alive: after :meth:`shutdown`, the stuck ones."""
        with self._guard:
            return [th for th in self._workers if th.is_alive()]

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._guard:
            self._closed = True
            threads = list(self._workers)
        if cancel_futures:
            while True:
                try:
                    item = self._work.get_nowait()
                except queue.Empty:
                    break
                if item is not None:
                    item[0].cancel()
        self._work.put(None)  # each worker passes it on when it has no work left
        if not wait:
            return
        deadline = time.monotonic() + self.grace_s
        for th in threads:
            th.join(max(0.0, deadline - time.monotonic()))
        stuck = [th for th in threads if th.is_alive()]
        if stuck:
            frames = sys._current_frames()
            for th in stuck:
                where = "".join(traceback.format_stack(frames[th.ident])[-4:]) if th.ident in frames else "?"
                log.error("thread %s still inside a call %g s after its loop shut down; left "
                          "behind (a daemon thread): %s", th.name, self.grace_s, where.strip())


def install(loop: asyncio.AbstractEventLoop, grace_s: float = SHUTDOWN_GRACE_S) -> BoundedExecutor:
    """Give ``loop`` a :class:`BoundedExecutor` as its default executor; returns it."""
    ex = BoundedExecutor(grace_s=grace_s)
    loop.set_default_executor(ex)
    return ex


class BoundedExecutorPolicy(asyncio.DefaultEventLoopPolicy):
    """Every new event loop gets a :class:`BoundedExecutor` (``asyncio.run``'s too)."""

    def __init__(self, grace_s: float = SHUTDOWN_GRACE_S) -> None:
        super().__init__()
        self.grace_s = grace_s

    def new_event_loop(self) -> asyncio.AbstractEventLoop:
        loop = super().new_event_loop()
        install(loop, self.grace_s)
        return loop


def run_to_exit(main: Coroutine[Any, Any, int], grace_s: float = SHUTDOWN_GRACE_S) -> int:
    """``asyncio.run(main)``, except that a thread stuck in a call that never returns
    cannot keep the process alive once ``main`` is done.

    mavsdk.asyncio runs MAVSDK's blocking calls in the loop's default executor, and
    ``asyncio.run`` joins that executor's threads without a deadline: a mission
    transfer MAVSDK never answered kept a daemon that had logged "stopped" alive for
    47 minutes after SIGTERM (systemd would SIGKILL it after TimeoutStopSec, the
    crew's `riverine daemon` in a terminal would simply hang). Here ``main`` has
    closed the recorder and the link before it returns, so what is left is a thread
    holding nothing of ours: wait ``grace_s`` for it, then exit without it
    (``os._exit``: a daemon thread inside a C call must not meet interpreter teardown).
    Tasks left running are cancelled and waited for ``grace_s`` at most too.
    """
    loop = asyncio.new_event_loop()
    executor = install(loop, grace_s)  # its shutdown waits grace_s at most
    code = 1
    try:
        asyncio.set_event_loop(loop)
        code = loop.run_until_complete(main)
    finally:
        try:
            tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
            if tasks:
                log.info("cancelling %d task(s) left at exit: %s", len(tasks),
                         ", ".join(f"{t.get_name()} {t.get_coro()!r}" for t in tasks))
            for t in tasks:
                t.cancel()
            if tasks:
                _, stuck_tasks = loop.run_until_complete(asyncio.wait(tasks, timeout=grace_s))
                for t in stuck_tasks:
                    frames = "; ".join(f"{f.f_code.co_name} ({Path(f.f_code.co_filename).name}:{f.f_lineno})"
                                       for f in t.get_stack())
                    log.error("task %s still running %g s after it was cancelled at exit: %s",
                              t.get_name(), grace_s, frames)
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            asyncio.set_event_loop(None)
            loop.close()  # shuts the executor down without waiting for its threads
        executor.shutdown(wait=True)  # waits grace_s at most, and logs where any is stuck
        stuck = executor.live_threads()
        if stuck:
            exc = sys.exc_info()[1]
            if exc is not None:
                log.error("failed", exc_info=exc)
                code = 1
            log.error("%d thread(s) still inside a MAVSDK call %g s after the program stopped; "
                      "exiting without them (exit %d)", len(stuck), grace_s, code)
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    return code


__all__ = ["BoundedExecutor", "BoundedExecutorPolicy", "install", "run_to_exit", "SHUTDOWN_GRACE_S",
           "THREAD_PREFIX"]
