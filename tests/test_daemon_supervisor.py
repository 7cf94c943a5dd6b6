"""Supervised tasks: restart with backoff, critical failures stop the daemon."""

from __future__ import annotations

import asyncio
import logging

import pytest

from onboard.daemon.supervisor import Supervisor


async def test_failing_sensor_task_is_restarted_with_backoff_and_others_live(
        caplog: pytest.LogCaptureFixture) -> None:
    sup = Supervisor(backoff_initial_s=0.01, backoff_max_s=0.04)
    starts: list[float] = []
    loop = asyncio.get_running_loop()
    healthy_ticks = 0

    async def flaky() -> None:
        starts.append(loop.time())
        if len(starts) < 5:
            raise OSError(f"/dev/ttyUSB0 unplugged ({len(starts)})")
        await asyncio.Event().wait()

    async def steady() -> None:
        nonlocal healthy_ticks
        while True:
            healthy_ticks += 1
            await asyncio.sleep(0.005)

    caplog.set_level(logging.DEBUG, logger="onboard.daemon.supervisor")
    sup.start("sensor:depth", flaky)
    sup.start("control", steady, critical=True)
    for _ in range(200):
        if len(starts) >= 5:
            break
        await asyncio.sleep(0.01)
    info = sup.tasks["sensor:depth"]
    assert len(starts) == 5 and info.restarts == 4 and info.state == "running"
    assert "unplugged (4)" in (info.last_error or "")
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    assert gaps[0] >= 0.009 and gaps[-1] >= 0.035, f"backoff must grow to the cap: {gaps}"
    assert sup.fatal is not None and not sup.fatal.done(), "a sensor must not stop the daemon"
    assert healthy_ticks > 5
    assert sup.healthy() == (True, "all critical tasks running")
    warnings = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1, "WARNING on the first failure, DEBUG after"
    await sup.stop()
    assert info.state == "stopped"


async def test_critical_failure_is_fatal() -> None:
    sup = Supervisor()

    async def broken() -> None:
        raise RuntimeError("socket gone")

    sup.start("control", broken, critical=True)
    assert sup.fatal is not None
    reason = await asyncio.wait_for(sup.fatal, 2)
    assert reason == "control: RuntimeError: socket gone"
    assert sup.healthy() == (False, "control is failed")
    await sup.stop()


async def test_names_are_unique_and_tasks_named() -> None:
    sup = Supervisor()

    async def idle() -> None:
        await asyncio.Event().wait()

    sup.start("recorder", idle)
    with pytest.raises(ValueError, match="already supervised"):
        sup.start("recorder", idle)
    await asyncio.sleep(0)
    names = {t.get_name() for t in asyncio.all_tasks()}
    assert {"recorder", "supervise:recorder"} <= names
    await sup.stop()
