"""WATCHDOG=1 only while the health check passes (real AF_UNIX datagram socket)."""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable
from pathlib import Path

import pytest

from onboard.common.config import Config, ControlConfig, DataConfig, VehicleConfig
from onboard.daemon.app import Daemon
from onboard.daemon.systemd_notify import SystemdNotifier


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _collect(sock: socket.socket, seconds: float) -> list[str]:
    loop = asyncio.get_running_loop()
    out: list[str] = []
    end = loop.time() + seconds
    while (left := end - loop.time()) > 0:
        try:
            data = await asyncio.wait_for(loop.sock_recv(sock, 4096), left)
        except TimeoutError:
            break
        out.extend(data.decode().split("\n"))
    return out


async def _until(sock: socket.socket, seconds: float, pred: Callable[[str], bool]) -> bool:
    """Read messages until one satisfies ``pred`` (True) or ``seconds`` pass (False)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while (left := end - loop.time()) > 0:
        try:
            data = await asyncio.wait_for(loop.sock_recv(sock, 4096), left)
        except TimeoutError:
            return False
        if any(pred(m) for m in data.decode().split("\n")):
            return True
    return False


@pytest.mark.timeout(30)
async def test_watchdog_stops_when_the_health_check_fails(tmp_path: Path) -> None:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.setblocking(False)
    cfg = Config(vehicle=VehicleConfig(url=f"udpin://127.0.0.1:{free_udp_port()}", connect_timeout_s=1),
                 data=DataConfig(dir=str(tmp_path / "data")),
                 control=ControlConfig(socket=str(tmp_path / "c.sock"), group=""))
    notifier = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "notify"),
                                "WATCHDOG_USEC": "200000"})
    daemon = Daemon(cfg, notifier)
    run = asyncio.create_task(daemon.run(), name="daemon-under-test")
    try:
        loop = asyncio.get_running_loop()
        first = await asyncio.wait_for(loop.sock_recv(notify, 4096), 10)
        assert first.startswith(b"READY=1"), first
        healthy = await _collect(notify, 1.0)
        assert healthy.count("WATCHDOG=1") >= 4, healthy   # every 0.1 s, give or take
        # Break something the health check really exercises: the socket file vanishes,
        # so no client can reach the daemon any more.
        os.unlink(cfg.control.socket)
        # Pings sent before the daemon noticed (a check in flight, or datagrams queued on
        # a busy machine) may still arrive: from its "unhealthy" on, not one more.
        noticed = await _until(notify, 10.0, lambda m: m.startswith("STATUS=") and
                               "unhealthy: control socket round trip failed" in m)
        assert noticed, "the daemon did not report the failed health check"
        broken = await _collect(notify, 1.0)
        assert "WATCHDOG=1" not in broken, broken
        assert daemon.last_health[0] is False
    finally:
        daemon.request_stop("test over")
        assert await asyncio.wait_for(run, 10) == 0
        notify.close()
