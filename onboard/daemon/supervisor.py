"""Named, supervised tasks for the daemon.

Every task has a name and a reference held here until it ends (no
fire-and-forget). A *restartable* task (a sensor, the GCS heartbeat) that fails is
started again after a capped exponential backoff — WARNING on the first failure
of a run of failures, DEBUG after — and never takes the daemon down. A *critical*
task (the control socket, the recorder) that fails stops the daemon with exit
code 1, so systemd's ``Restart=on-failure`` brings it back clean.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from drivers.shared.backoff import Backoff

log = logging.getLogger(__name__)

TaskFactory = Callable[[], Awaitable[None]]


@dataclass(slots=True)
class TaskInfo:
    """What the supervisor knows about one task (shown by ``riverine status``)."""

    name: str
    critical: bool
    state: str = "starting"  # running | backoff | stopped | failed
    restarts: int = 0
    last_error: str | None = None
    started_mono: float = 0.0
    next_start_mono: float | None = None
    task: asyncio.Task[None] | None = field(default=None, repr=False)

    def as_dict(self) -> dict[str, object]:
        return {"state": self.state, "restarts": self.restarts, "last_error": self.last_error,
                "critical": self.critical}


class Supervisor:
    """Runs named tasks; restarts the restartable ones with backoff."""

    def __init__(self, *, backoff_initial_s: float = 0.5, backoff_max_s: float = 30.0,
                 stable_after_s: float = 60.0) -> None:
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.stable_after_s = stable_after_s
        self.tasks: dict[str, TaskInfo] = {}
        self._runners: dict[str, asyncio.Task[None]] = {}
        self.fatal: asyncio.Future[str] | None = None

    def start(self, name: str, factory: TaskFactory, *, critical: bool = False) -> TaskInfo:
        if name in self.tasks:
            raise ValueError(f"task {name!r} already supervised")
        loop = asyncio.get_running_loop()
        if self.fatal is None:
            self.fatal = loop.create_future()
        info = TaskInfo(name, critical)
        self.tasks[name] = info
        runner = loop.create_task(self._run(info, factory), name=f"supervise:{name}")
        self._runners[name] = runner
        runner.add_done_callback(functools.partial(self._forget, name))
        return info

    def _forget(self, name: str, _task: asyncio.Task[None]) -> None:
        self._runners.pop(name, None)

    async def _run(self, info: TaskInfo, factory: TaskFactory) -> None:
        backoff = Backoff(self.backoff_initial_s, self.backoff_max_s)
        failures = 0
        loop = asyncio.get_running_loop()
        while True:
            info.state = "running"
            info.started_mono = time.monotonic()
            info.next_start_mono = None
            task = loop.create_task(_await(factory), name=info.name)
            info.task = task
            try:
                try:
                    await task
                except asyncio.CancelledError as err:
                    me = asyncio.current_task()
                    if me is not None and me.cancelling():
                        raise  # we are being stopped: never swallow that
                    # The task was cancelled by something else (a library cancelling
                    # itself): for supervision that is a failure like any other.
                    raise RuntimeError("the task was cancelled from inside") from err
            except asyncio.CancelledError:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
                info.state = "stopped"
                raise
            except Exception as err:  # supervision point: logged with its type, handled
                info.last_error = f"{type(err).__name__}: {err}"
                if info.critical:
                    info.state = "failed"
                    log.error("critical task %s failed: %s", info.name, info.last_error,
                              exc_info=err)
                    if self.fatal is not None and not self.fatal.done():
                        self.fatal.set_result(f"{info.name}: {info.last_error}")
                    return
                if time.monotonic() - info.started_mono >= self.stable_after_s:
                    failures = 0
                    backoff.reset()
                failures += 1
                level = logging.WARNING if failures == 1 else logging.DEBUG
                log.log(level, "task %s failed (%s); restart %d in %.1f s", info.name,
                        info.last_error, info.restarts + 1, backoff.delay_s)
            else:
                info.state = "stopped"
                if info.critical and self.fatal is not None and not self.fatal.done():
                    self.fatal.set_result(f"{info.name}: ended")
                return
            finally:
                info.task = None
            info.state = "backoff"
            delay = backoff.take()
            info.next_start_mono = time.monotonic() + delay
            await asyncio.sleep(delay)
            info.restarts += 1

    def healthy(self) -> tuple[bool, str]:
        """False if a critical task is not running."""
        for info in self.tasks.values():
            if info.critical and info.state != "running":
                return False, f"{info.name} is {info.state}"
        return True, "all critical tasks running"

    async def stop(self, timeout_s: float = 5.0) -> None:
        """Cancel everything, newest first, and wait for it."""
        runners = list(reversed(list(self._runners.values())))
        for r in runners:
            r.cancel()
        if runners:
            await asyncio.wait(runners, timeout=timeout_s)


async def _await(factory: TaskFactory) -> None:
    await factory()
