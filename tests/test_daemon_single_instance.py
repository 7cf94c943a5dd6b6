"""One daemon per boat, and the second one harmless (issue 22).

Real daemons as subprocesses, real sockets: a second ``riverine daemon`` with the same
config (an operator typing it over SSH, a unit started twice) exits 1 naming the
running daemon's pid, and the running daemon's socket, status and health are as they
were; two started at the same moment leave exactly one running; a SIGKILLed daemon's
successor takes over its stale socket. Once the second daemon deleted the first one's
socket on its way out, cutting the crew off from a boat that was surveying.

No autopilot is needed for what is under test: the vehicle URL points at a closed
port and the daemon goes READY after its short connect wait, saying so.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from onboard.daemon.instance import AlreadyRunning, InstanceLock, holder

RIVERINE = [sys.executable, "-m", "onboard.cli"]
#: How long a daemon may take to start on a loaded machine (MAVSDK's server included).
START_S = 90.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _config(path: Path, data: Path, sock: Path) -> Path:
    path.write_text(f"""version = 1
boat_id = "one-boat"

[vehicle]
url = "tcpout://127.0.0.1:{_free_port()}"
connect_timeout_s = 1

[data]
dir = "{data}"
min_free_mb = 10

[control]
socket = "{sock}"
group = ""
""")
    return path


class Proc:
    """``riverine daemon`` as systemd would run it: READY=1 comes over NOTIFY_SOCKET."""

    def __init__(self, work: Path, cfg: Path, name: str) -> None:
        self.notify_path = work / f"notify-{name}"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.log_path = work / f"{name}.log"
        self.log = open(self.log_path, "ab")
        self.proc = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg)],
                                     stdout=self.log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, NOTIFY_SOCKET=str(self.notify_path)))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready_or_exit(self, timeout_s: float = START_S) -> str:
        """"ready" once READY=1 came, or "exited" if the process ended first."""
        deadline = time.monotonic() + timeout_s
        self.notify.settimeout(0.2)
        while time.monotonic() < deadline:
            try:
                if b"READY=1" in self.notify.recv(4096):
                    return "ready"
            except TimeoutError:
                pass
            if self.proc.poll() is not None:
                return "exited"
        raise AssertionError(f"daemon {self.pid} neither ready nor gone in {timeout_s:g} s: "
                             f"{self.text()[-2000:]}")

    def text(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int | None:
        try:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    return self.proc.wait(30)
                except subprocess.TimeoutExpired:  # the test fails; nothing outlives it
                    self.proc.kill()
                    self.proc.wait()
                    raise
            return self.proc.returncode
        finally:
            self.log.close()
            self.notify.close()


def _status(sock: Path) -> dict[str, Any]:
    out = subprocess.run([*RIVERINE, "status", "--json", "--socket", str(sock)],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def _healthy_since(sock: Path, uptime_s: float, timeout_s: float = 60.0) -> dict[str, Any]:
    """The daemon's status once a health check made after ``uptime_s`` has passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = _status(sock)
        # Health runs every second: 3 s later at least two checks have been made since.
        if st["uptime_s"] >= uptime_s + 3.0 and st["health"]["alive"]:
            return st
        assert time.monotonic() < deadline, f"no passing health check: {st['health']}"
        time.sleep(0.3)


@pytest.fixture
def boat(tmp_path: Path) -> tuple[Path, Path]:
    sock = tmp_path / "run" / "control.sock"
    return _config(tmp_path / "riverine.toml", tmp_path / "data", sock), sock


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_second_daemon_names_the_running_pid_and_leaves_it_alone(
        tmp_path: Path, boat: tuple[Path, Path]) -> None:
    cfg, sock = boat
    first = Proc(tmp_path, cfg, "first")
    try:
        assert first.wait_ready_or_exit() == "ready", first.text()
        before = _status(sock)
        assert before["pid"] == first.pid
        inode = sock.stat().st_ino

        second = subprocess.run([*RIVERINE, "daemon", "--config", str(cfg)],
                                capture_output=True, text=True, timeout=START_S, check=False)
        assert second.returncode == 1, second.stderr
        assert f"another riverine daemon is running (pid {first.pid}" in second.stderr, second.stderr
        assert "already listening" not in second.stderr

        # The running daemon's socket, status and health are as they were.
        assert sock.is_socket() and sock.stat().st_ino == inode, "the running daemon's socket"
        after = _healthy_since(sock, before["uptime_s"])
        assert after["pid"] == first.pid and after["boat_id"] == before["boat_id"]
        assert after["health"]["alive"], after["health"]
        watch = subprocess.run([*RIVERINE, "status", "--socket", str(sock)], capture_output=True,
                               text=True, timeout=60, check=False)
        assert f"daemon pid {first.pid}" in watch.stdout, watch.stdout
        assert "health check failed" not in first.text()

        # The same with only the data directory shared, and with only the socket shared.
        other_sock = _config(tmp_path / "other-sock.toml", tmp_path / "data", tmp_path / "o.sock")
        other_data = _config(tmp_path / "other-data.toml", tmp_path / "data2", sock)
        for other, what in ((other_sock, "data directory"), (other_data, "control socket")):
            out = subprocess.run([*RIVERINE, "daemon", "--config", str(other)],
                                 capture_output=True, text=True, timeout=START_S, check=False)
            assert out.returncode == 1, out.stderr
            assert f"(pid {first.pid}" in out.stderr and what in out.stderr, out.stderr
        assert not (tmp_path / "o.sock").exists(), "refused before binding a socket of its own"
        assert sock.stat().st_ino == inode
        assert _status(sock)["pid"] == first.pid
    finally:
        assert first.stop() == 0, first.text()[-2000:]
    assert not sock.exists(), "the daemon that bound the socket removes it"


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_two_daemons_started_at_once_leave_exactly_one(
        tmp_path: Path, boat: tuple[Path, Path]) -> None:
    cfg, sock = boat
    procs = [Proc(tmp_path, cfg, "a"), Proc(tmp_path, cfg, "b")]
    try:
        outcomes = [p.wait_ready_or_exit() for p in procs]
        assert sorted(outcomes) == ["exited", "ready"], [p.text()[-1500:] for p in procs]
        runner = procs[outcomes.index("ready")]
        loser = procs[outcomes.index("exited")]
        assert loser.proc.returncode == 1
        assert f"another riverine daemon is running (pid {runner.pid}" in loser.text(), loser.text()
        st = _healthy_since(sock, 0.0)
        assert st["pid"] == runner.pid
    finally:
        codes = [p.stop() for p in procs]
    assert sorted(c for c in codes if c is not None) == [0, 1]


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_sigkilled_daemons_successor_takes_over(tmp_path: Path, boat: tuple[Path, Path]) -> None:
    cfg, sock = boat
    first = Proc(tmp_path, cfg, "first")
    try:
        assert first.wait_ready_or_exit() == "ready", first.text()
        first.proc.kill()  # what a crash or the OOM killer does: no clean-up at all
        first.proc.wait(30)
    finally:
        first.stop()
    assert sock.is_socket(), "a SIGKILLed daemon leaves its socket behind"
    second = Proc(tmp_path, cfg, "second")
    try:
        assert second.wait_ready_or_exit() == "ready", second.text()
        st = _healthy_since(sock, 0.0)
        assert st["pid"] == second.pid
    finally:
        assert second.stop() == 0, second.text()[-2000:]


# -- the lock itself ---------------------------------------------------------------------

def _contend(path: str, start: Any, results: Any) -> None:
    lock = InstanceLock(Path(path), "the test's boat")
    start.wait()
    try:
        lock.acquire()
    except AlreadyRunning as err:
        results.put(("refused", os.getpid(), err.pid))
        return
    results.put(("held", os.getpid(), None))
    time.sleep(3.0)  # hold it while the others try
    lock.release()


@pytest.mark.timeout(120)
def test_of_many_processes_racing_for_the_lock_exactly_one_wins(tmp_path: Path) -> None:
    ctx = multiprocessing.get_context("spawn")
    start, results = ctx.Event(), ctx.Queue()
    path = tmp_path / "daemon.lock"
    procs = [ctx.Process(target=_contend, args=(str(path), start, results)) for _ in range(6)]
    for p in procs:
        p.start()
    start.set()
    got = [results.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(30)
    winners = [pid for what, pid, _ in got if what == "held"]
    assert len(winners) == 1, got
    # Every loser names the winner (from the kernel's lock table, or the file it wrote).
    assert all(named == winners[0] for what, _, named in got if what == "refused"), got


def test_a_lock_is_free_again_when_its_holder_is_gone_and_names_nobody_dead(tmp_path: Path) -> None:
    path = tmp_path / "daemon.lock"
    child = subprocess.Popen([sys.executable, "-c",
                              "import sys, time; from pathlib import Path\n"
                              "from onboard.daemon.instance import InstanceLock\n"
                              "InstanceLock(Path(sys.argv[1]), 'x').acquire()\n"
                              "print('held', flush=True); time.sleep(600)\n", str(path)],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline() == "held\n"
        assert holder(path)[0] == child.pid
        with pytest.raises(AlreadyRunning, match=f"pid {child.pid}"):
            InstanceLock(path, "x").acquire()
    finally:
        child.kill()
        child.wait()
    assert holder(path) == (None, None), "a dead holder is nobody"
    mine = InstanceLock(path, "x")
    mine.acquire()
    try:
        assert holder(path)[0] == os.getpid()
    finally:
        mine.release()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run a child as another user")
def test_another_user_is_told_who_holds_the_boat_not_only_permission_denied() -> None:
    # A crew login (in the service's group, not its user) typing `riverine daemon` over
    # SSH cannot even open the service's lock file for writing: it is still told the pid.
    import shutil
    import tempfile

    work = Path(tempfile.mkdtemp(prefix="riverine-lock-"))
    try:
        work.chmod(0o755)  # the other user must reach the file, as the group reaches /var/lib/riverine
        path = work / "daemon.lock"
        mine = InstanceLock(path, "the boat's data directory")
        mine.acquire()
        path.chmod(0o644)
        script = ("import os, sys\n"
                  "from pathlib import Path\n"
                  "from onboard.daemon.instance import AlreadyRunning, InstanceLock\n"
                  "os.setgid(65534); os.setuid(65534)  # imported as root, locking as nobody\n"
                  "try:\n"
                  "    InstanceLock(Path(sys.argv[1]), 'x').acquire()\n"
                  "except AlreadyRunning as err:\n"
                  "    print('refused', err.pid)\n"
                  "except PermissionError:\n"
                  "    print('permission')\n")
        root = str(Path(__file__).resolve().parents[1])

        def attempt() -> str:
            out = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True,
                                 text=True, timeout=60, check=False, cwd=root,
                                 env=dict(os.environ, PYTHONPATH=root))
            assert out.returncode == 0, out.stderr
            return out.stdout.strip()

        try:
            assert attempt() == f"refused {os.getpid()}"
        finally:
            mine.release()
        assert attempt() == "permission", "a free lock names nobody: the error is the real one"
    finally:
        shutil.rmtree(work, ignore_errors=True)
