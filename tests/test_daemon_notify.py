"""sd_notify against a real AF_UNIX datagram socket, as systemd would listen."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from onboard.daemon.systemd_notify import SystemdNotifier


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(2.0)
    yield sock, path
    sock.close()


def _recv(sock: socket.socket) -> list[str]:
    return sock.recv(4096).decode().split("\n")


def test_ready_status_watchdog_reach_the_socket(
        notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("Connected to the\nautopilot; 2 sensors open")
    assert _recv(sock) == ["READY=1", "STATUS=Connected to the autopilot; 2 sensors open"]
    assert n.watchdog_ping()
    assert _recv(sock) == ["WATCHDOG=1"]
    assert n.status("Surveying line 3 of 9.")
    assert _recv(sock) == ["STATUS=Surveying line 3 of 9."]
    assert n.stopping("Stopping.")
    assert _recv(sock) == ["STOPPING=1", "STATUS=Stopping."]
    assert n.sent == 4


def test_abstract_namespace_socket() -> None:
    name = f"riverine-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(b"\0" + name.encode())
        sock.settimeout(2.0)
        assert SystemdNotifier({"NOTIFY_SOCKET": "@" + name}).watchdog_ping()
        assert sock.recv(100) == b"WATCHDOG=1"


def test_off_systemd_does_nothing() -> None:
    n = SystemdNotifier({})
    assert not n.enabled
    assert n.watchdog_interval_s is None
    assert not n.ready("x") and not n.watchdog_ping() and not n.status("y")


def test_never_raises_when_systemd_went_away(tmp_path: Path,
                                             caplog: pytest.LogCaptureFixture) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.enabled
    assert not n.watchdog_ping()
    assert not n.ready("still fine")
    warnings = [r for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1, "warn once, then debug"


def test_watchdog_interval_is_half_of_watchdog_usec() -> None:
    assert SystemdNotifier({"WATCHDOG_USEC": "30000000"}).watchdog_interval_s == 15.0
    me = str(os.getpid())
    assert SystemdNotifier({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": me}) \
        .watchdog_interval_s == 2.0
    assert SystemdNotifier({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": "1"}) \
        .watchdog_interval_s is None, "the watchdog is meant for another process"
    assert SystemdNotifier({"WATCHDOG_USEC": "junk"}).watchdog_interval_s is None
    assert SystemdNotifier({"WATCHDOG_USEC": "0"}).watchdog_interval_s is None


@pytest.mark.timeout(30)
def test_a_full_systemd_queue_never_blocks(tmp_path: Path) -> None:
    path = str(tmp_path / "full")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(path)  # nobody reads: the queue fills up
        n = SystemdNotifier({"NOTIFY_SOCKET": path})
        # A blocking send would wait for a reader forever: the test's timeout catches it.
        results = [n.watchdog_ping() for _ in range(2000)]
        assert results[0] and not results[-1]
