"""The daemon as a process: READY, the real CLI over the real socket, watchdog, SIGTERM."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

RIVERINE = [sys.executable, "-m", "onboard.cli"]


@dataclass
class Running:
    proc: subprocess.Popen[str]
    sock: Path
    data: Path
    notify: socket.socket
    received: queue.Queue[list[str]] = field(default_factory=queue.Queue)
    counts: Counter[str] = field(default_factory=Counter)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        # Read as systemd does, all the time: a unix datagram socket queues only
        # net.unix.max_dgram_qlen (10) messages, and the daemon's sends don't block, so
        # WATCHDOG=1s left unread while the test runs the CLI would crowd out STOPPING=1.
        self._reader = threading.Thread(target=self._read_notify, daemon=True)
        self._reader.start()

    def _read_notify(self) -> None:
        self.notify.settimeout(0.1)
        while not self._stop.is_set():
            try:
                msg = self.notify.recv(4096).decode().split("\n")
            except TimeoutError:
                continue
            except OSError:
                return
            self.counts.update(msg)
            self.received.put(msg)

    def close(self) -> None:
        self._stop.set()
        self._reader.join(5)
        self.notify.close()

    def messages(self, timeout_s: float = 10.0) -> Iterator[list[str]]:
        while True:
            try:
                yield self.received.get(timeout=timeout_s)
            except queue.Empty:
                raise TimeoutError(f"no notify message in {timeout_s} s") from None

    def wait_for(self, line: str, timeout_s: float = 15.0) -> list[list[str]]:
        seen = []
        deadline = time.monotonic() + timeout_s
        for msg in self.messages(timeout_s):
            seen.append(msg)
            if line in msg:
                return seen
            if time.monotonic() > deadline:
                break
        raise AssertionError(f"{line} not received; got {seen}")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cli(*args: str, sock: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RIVERINE, *args, "--socket", str(sock)], capture_output=True,
                          text=True, timeout=30, check=False)


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Running]:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="1000000")
    sock = tmp_path / "run" / "control.sock"
    proc = subprocess.Popen(
        [*RIVERINE, "daemon", "--data-dir", str(tmp_path / "data"), "--socket", str(sock),
         "--set", "control.group=", "--set", "vehicle.connect_timeout_s=1",
         "--vehicle-url", f"udpin://127.0.0.1:{free_udp_port()}"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    running = Running(proc, sock, tmp_path / "data", notify)
    try:
        running.wait_for("READY=1")
        yield running
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
        running.close()


@pytest.mark.timeout(60)
def test_ready_status_watch_watchdog_and_sigterm(daemon: Running) -> None:
    # WATCHDOG=1 arrives, at least once per half of WATCHDOG_USEC, after health checks.
    daemon.wait_for("WATCHDOG=1")
    out = cli("status", "--json", sock=daemon.sock)
    assert out.returncode == 0, out.stderr
    status = json.loads(out.stdout)
    assert status["mission"]["state"] == "no link"
    assert status["vehicle"]["connected"] is False
    assert status["health"]["ok"] is True
    assert status["tasks"]["control"]["state"] == "running"
    assert status["pid"] == daemon.proc.pid

    watch = cli("status", "--watch", "--count", "2", "--interval", "0.1", sock=daemon.sock)
    assert watch.returncode == 0, watch.stderr
    lines = watch.stdout.splitlines()
    assert len([ln for ln in lines if ln.startswith("---")]) == 2
    assert max(len(ln) for ln in lines) <= 60, lines
    for label in ("line", "depth", "fix", "sonar", "batt", "log"):
        assert any(ln.startswith(label) for ln in lines), label
    assert any(ln.startswith("[") and ln.rstrip().endswith("%") for ln in lines)

    logs = cli("mission", "load", str(daemon.sock.parent / "missing.plan"), sock=daemon.sock)
    assert logs.returncode == 2 and "missing.plan" in logs.stderr

    start = cli("mission", "start", sock=daemon.sock)
    assert start.returncode == 1 and "no link to the autopilot" in start.stderr

    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(15) == 0
    daemon.wait_for("STOPPING=1")
    assert not daemon.sock.exists(), "the socket is removed on exit"
    assert "permission denied" not in (daemon.proc.stdout.read() if daemon.proc.stdout else "")


def test_status_without_daemon_is_a_runtime_failure(tmp_path: Path) -> None:
    out = cli("status", sock=tmp_path / "none.sock")
    assert out.returncode == 1
    assert "does not exist: is the daemon running" in out.stderr
    # --watch keeps watching (the daemon may be restarting) and says why it sees nothing.
    watch = cli("status", "--watch", "--count", "2", "--interval", "0.1",
                sock=tmp_path / "none.sock")
    assert watch.returncode == 0
    assert watch.stdout.count("! no daemon: control socket") == 2


@pytest.mark.timeout(60)
def test_sigterm_while_waiting_for_the_autopilot_exits_0_at_once(tmp_path: Path) -> None:
    sock = tmp_path / "control.sock"
    proc = subprocess.Popen(
        [*RIVERINE, "daemon", "--data-dir", str(tmp_path / "data"), "--socket", str(sock),
         "--set", "control.group=", "--set", "vehicle.connect_timeout_s=30",
         "--vehicle-url", f"udpin://127.0.0.1:{free_udp_port()}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20
        while not sock.exists():
            assert time.monotonic() < deadline, "the control socket never appeared"
            time.sleep(0.05)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        # Well before the 30 s connect timeout runs out (a busy machine may take seconds).
        assert proc.wait(20) == 0, "SIGTERM must not wait out the 30 s connect timeout"
        print(f"exited {time.monotonic() - t0:.2f} s after SIGTERM")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
