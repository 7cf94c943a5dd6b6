"""Sensors in the daemon: a sounder on a pty shows in status; a failing sensor task
is restarted and never takes the daemon down."""

from __future__ import annotations

import asyncio
import functools
import os
import pty
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from onboard.common.config import Config, ControlConfig, DataConfig, SensorConfig, VehicleConfig
from onboard.daemon.app import Daemon
from onboard.daemon.supervisor import Supervisor


def free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def nmea(body: str) -> bytes:
    cs = functools.reduce(lambda a, c: a ^ ord(c), body, 0)
    return f"${body}*{cs:02X}\r\n".encode()


@pytest.fixture
async def sounder_daemon(tmp_path: Path) -> AsyncIterator[tuple[Daemon, int]]:
    master, slave = pty.openpty()
    cfg = Config(vehicle=VehicleConfig(url=f"udpin://127.0.0.1:{free_udp_port()}", connect_timeout_s=1),
                 data=DataConfig(dir=str(tmp_path / "data")),
                 control=ControlConfig(socket=str(tmp_path / "c.sock"), group=""),
                 sensors=(SensorConfig("depth", url=os.ttyname(slave), baud=4800,
                                       offset_m=0.5),
                          SensorConfig("sidescan", kind="sidescan", url="/dev/nonexistent-ss",
                                       required=False)))
    daemon = Daemon(cfg)
    daemon.supervisor = Supervisor(backoff_initial_s=0.05, backoff_max_s=0.2)
    run = asyncio.create_task(daemon.run(), name="daemon-under-test")
    try:
        yield daemon, master
    finally:
        daemon.request_stop("test over")
        assert await asyncio.wait_for(run, 10) == 0
        os.close(master)
        os.close(slave)


async def _until(pred: Any, timeout_s: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():
        if loop.time() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.02)


@pytest.mark.timeout(30)
async def test_sounding_on_a_pty_reaches_status(sounder_daemon: tuple[Daemon, int]) -> None:
    daemon, master = sounder_daemon
    await _until(lambda: daemon.sensors.states["depth"].opened.is_set())
    for _ in range(100):  # a sounder repeats itself; the first may race the port opening
        os.write(master, nmea("SDDBT,11.2,f,3.42,M,1.8,F"))
        await asyncio.sleep(0.05)
        if daemon.status()["depth"].get("depth_m") is not None:
            break
    status = daemon.status()
    assert status["depth"]["depth_m"] == pytest.approx(3.92)   # 3.42 + 0.5 draft
    assert status["sensors"]["depth"]["state"] == "connected"
    assert status["sonar"]["state"] == "disconnected"
    assert "sidescan disconnected" in daemon.sentence()


@pytest.mark.timeout(30)
async def test_failing_sensor_task_restarts_and_daemon_stays(
        sounder_daemon: tuple[Daemon, int]) -> None:
    daemon, master = sounder_daemon
    failures = {"left": 2}
    got: list[float] = []

    def sink(name: str, item: Any) -> None:
        if getattr(item, "depth_m", None) is None:
            return
        if failures["left"]:
            failures["left"] -= 1
            raise RuntimeError("recorder sink bug")
        got.append(item.depth_m)

    daemon.sensors.add_sink(sink)
    await _until(lambda: daemon.sensors.states["depth"].opened.is_set())
    info = daemon.supervisor.tasks["sensor:depth"]
    for i in range(200):
        os.write(master, nmea(f"SDDPT,{2 + i * 0.1:.1f},0.5"))
        await asyncio.sleep(0.05)
        if got:
            break
    assert got, f"readings flow again after the restarts {info} {daemon.sensors.as_dict()}"
    assert info.restarts == 2 and "recorder sink bug" in (info.last_error or "")
    assert not daemon.stop_event.is_set()
    assert daemon.supervisor.fatal is not None and not daemon.supervisor.fatal.done()
