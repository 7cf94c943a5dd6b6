"""One daemon per boat: an exclusive ``flock`` held for the daemon's whole life.

Two locks, each a small file that is never removed (removing a lock file lets two
processes lock two different files of the same name):

- ``<data.dir>/daemon.lock``: the boat's data (plans, mission record, MCAP logs);
- ``<control.socket>.lock``, beside the socket: the socket's path (taken by
  :class:`~onboard.daemon.control.ControlServer`), so that two daemons with different
  data directories still cannot fight over one socket.

The kernel decides who holds a lock, atomically, and releases it when the holder's
process ends however it ends (SIGKILL, a power cut's reboot): a successor needs no
clean-up and there is no window in which two daemons both believe they are alone, as
there was with "connect to the socket; if nobody answers, delete it". A daemon that
does not get a lock touches nothing of the running one's (its socket, files, logs)
and exits 1 naming the pid that holds it. The lock is taken on a file opened for
writing only by the daemon's own user (mode 0640), so reading the file (to learn the
pid) does not let others take it.

The holder's pid comes from the kernel (``/proc/locks``); the file's content (the pid
and the start time, written by the holder right after locking) is the fallback where
``/proc/locks`` does not name it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from pathlib import Path

from onboard.common.errors import OnboardError

LOCK_NAME = "daemon.lock"


class AlreadyRunning(OnboardError):
    """Another process holds the lock: this daemon must leave everything alone."""

    exit_code = 1

    def __init__(self, path: Path, what: str, pid: int | None, since: str | None) -> None:
        self.path = path
        self.pid = pid
        who = f"pid {pid}" if pid is not None else "a process whose pid is not known"
        when = f", since {since}" if since else ""
        super().__init__(
            f"another riverine daemon is running ({who}{when}): it holds {what} "
            f"(lock {path}). This one exits and leaves it alone; ask it with "
            f"`riverine status`, or stop it first (`systemctl stop riverine`).")


def socket_lock_path(socket_path: Path) -> Path:
    """The lock file that goes with a control socket: ``control.sock.lock`` beside it."""
    return socket_path.with_name(socket_path.name + ".lock")


class InstanceLock:
    """An exclusive, non-blocking ``flock`` on ``path``, held until :meth:`release`."""

    def __init__(self, path: Path, what: str) -> None:
        self.path = path
        self.what = what
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, **info: object) -> None:
        """Take the lock or raise :class:`AlreadyRunning` naming the holder.

        ``info`` goes into the file beside the pid (e.g. the socket path).
        OSError if the file cannot be created or opened (a directory we may not write).
        """
        if self._fd is not None:
            return
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
        except PermissionError:
            # Another user (a crew login typing `riverine daemon` over SSH while the
            # service runs): say who holds the boat, if anyone, rather than only EACCES.
            pid, since = holder(self.path, known_held=False)
            if pid is not None:
                raise AlreadyRunning(self.path, self.what, pid, since) from None
            raise
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid, since = holder(self.path)
            raise AlreadyRunning(self.path, self.what, pid, since) from None
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        record = {"pid": os.getpid(),
                  "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **info}
        with contextlib.suppress(OSError):  # only informative: the lock itself is what counts
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)

    def release(self) -> None:
        """Give the lock up (closing the file does it); the file stays, for the next one."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def holder(path: Path, known_held: bool = True) -> tuple[int | None, str | None]:
    """(pid, start time) of whoever holds the lock on ``path``, as far as can be told.

    ``known_held``: the lock was found taken (so the file's pid is believed, if alive,
    where the kernel's table does not name one); otherwise only the kernel's word counts.
    """
    pid = _kernel_holder(path)
    if pid is None and not known_held:
        return None, None
    since: str | None = None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        record = None
    if isinstance(record, dict):
        recorded = record.get("pid")
        if isinstance(recorded, int) and (recorded == pid or pid is None and _alive(recorded)):
            # The file may still name a dead predecessor for the microseconds between
            # the new holder's lock and its write: its start time is only shown if the
            # pids agree.
            pid = recorded
            since = str(record.get("started_utc") or "") or None
    return pid, since


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: alive, someone else's
        return True
    return True


def _kernel_holder(path: Path) -> int | None:
    """The pid ``/proc/locks`` gives for a lock on ``path``'s inode (Linux), if any."""
    try:
        st = path.stat()
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for line in lines:
        # "1: FLOCK  ADVISORY  WRITE 1234 08:02:131090 0 EOF"; "1: -> FLOCK ..." waits.
        fields = line.split()
        if len(fields) < 6 or fields[1] == "->" or fields[5] != dev:
            continue
        with contextlib.suppress(ValueError):
            pid = int(fields[4])
            if pid > 0:
                return pid
    return None
