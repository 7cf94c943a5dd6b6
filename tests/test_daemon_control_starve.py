"""Acceptance: 200 idle connections held open cannot lock the crew out of the boat.

The real daemon process, the real ``riverine status`` CLI, the real systemd notify
socket. 200 connections that never send a byte are held open from this process for
longer than the daemon's idle timeout (whichever the daemon closes are opened
again), while the CLI asks for the status again and again: every call answers, the
daemon's own health check stays green and the watchdog keeps being petted.
The latency target (1 s) is printed as a figure, not asserted (a busy CI machine);
``benchmarks/control.py`` measures it.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from test_daemon_e2e import RIVERINE, Running, cli, free_udp_port

from onboard.cli.control_client import ControlClient
from onboard.common import control_protocol

IDLE_CONNECTIONS = 200


class IdleCrowd:
    """``n`` connections that never send; any the daemon closes is opened again."""

    def __init__(self, path: Path, n: int) -> None:
        self.path = str(path)
        self.socks: list[socket.socket | None] = [None] * n
        self.reopened = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._hold, name="idle-crowd", daemon=True)

    def _open(self) -> socket.socket | None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(2.0)
        try:
            s.connect(self.path)
        except OSError:
            s.close()
            return None
        s.setblocking(False)
        return s

    def _alive(self, s: socket.socket) -> bool:
        try:
            return s.recv(4096) != b""  # an error line counts as alive: it was refused
        except BlockingIOError:
            return True
        except OSError:
            return False

    def _hold(self) -> None:
        while not self._stop.is_set():
            for i, s in enumerate(self.socks):
                if s is not None and self._alive(s):
                    continue
                if s is not None:
                    s.close()
                    self.reopened += 1
                self.socks[i] = self._open()
            self._stop.wait(1.0)  # bounded: at most n connects a second

    def open_count(self) -> int:
        return sum(s is not None for s in self.socks)

    def __enter__(self) -> IdleCrowd:
        for i in range(len(self.socks)):
            self.socks[i] = self._open()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10)
        for s in self.socks:
            if s is not None:
                s.close()


@pytest.mark.timeout(120)
def test_200_idle_connections_never_lock_out_status_nor_the_health_check(
        tmp_path: Path) -> None:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="1000000")
    sock = tmp_path / "run" / "control.sock"
    log = open(tmp_path / "daemon.log", "wb")
    proc = subprocess.Popen(
        [*RIVERINE, "daemon", "--data-dir", str(tmp_path / "data"), "--socket", str(sock),
         "--set", "control.group=", "--set", "vehicle.connect_timeout_s=1",
         "--vehicle-url", f"udpin://127.0.0.1:{free_udp_port()}"],
        env=env, stdout=log, stderr=subprocess.STDOUT)
    daemon = Running(proc, sock, tmp_path / "data", notify)  # type: ignore[arg-type]
    latencies: list[float] = []
    round_trips: list[float] = []
    try:
        daemon.wait_for("READY=1", 30)
        daemon.wait_for("WATCHDOG=1")
        with IdleCrowd(sock, IDLE_CONNECTIONS) as crowd:
            t_end = time.monotonic() + 20
            while crowd.open_count() < IDLE_CONNECTIONS and time.monotonic() < t_end:
                time.sleep(0.1)
            assert crowd.open_count() == IDLE_CONNECTIONS
            pings_before, statuses = daemon.counts["WATCHDOG=1"], []
            # Longer than the idle timeout, so the daemon's closing and the crowd's
            # reopening are part of what the status calls compete with.
            end = time.monotonic() + control_protocol.IDLE_TIMEOUT_S * 2 + 2
            while time.monotonic() < end:
                t0 = time.monotonic()
                out = cli("status", "--json", sock=sock)  # 30 s: the generous deadline
                latencies.append(time.monotonic() - t0)
                assert out.returncode == 0, out.stderr
                statuses.append(json.loads(out.stdout))
                t0 = time.monotonic()
                with ControlClient(sock, timeout_s=30) as client:
                    assert client.request("status")["health"]["ok"]
                round_trips.append(time.monotonic() - t0)
            pings = daemon.counts["WATCHDOG=1"] - pings_before
            assert crowd.reopened > 0, "the daemon closed idle connections"
        assert all(s["health"]["ok"] for s in statuses), \
            [s["health"] for s in statuses if not s["health"]["ok"]]
        assert all("unhealthy" not in s["sentence"] for s in statuses)
        seconds = control_protocol.IDLE_TIMEOUT_S * 2 + 2
        assert pings >= seconds / 2, f"{pings} watchdog pings in {seconds:.0f} s"
        assert statuses[-1]["health"]["watchdog_pings"] > statuses[0]["health"]["watchdog_pings"]
    finally:
        if latencies:
            print(f"\n`riverine status` with {IDLE_CONNECTIONS} idle connections held: "
                  f"{len(latencies)} calls, max {max(latencies):.2f} s, "
                  f"median {sorted(latencies)[len(latencies) // 2]:.2f} s (target 1 s, "
                  "CLI start-up included); the daemon's share (connect + status round trip): "
                  f"max {max(round_trips):.3f} s, median "
                  f"{sorted(round_trips)[len(round_trips) // 2]:.3f} s")
        if proc.poll() is None:
            proc.terminate()
        proc.wait(15)
        log.close()
        daemon.close()
