"""Start a real ArduPilot Rover SITL from tests and benchmarks (see ``../shared/sitl/README.md``).

::

    from support.sitl import SitlProcess, find_binary

    binary = find_binary()                  # $RIVERINE_SITL_BINARY or ../shared/sitl/ardurover
    with SitlProcess.start(binary, home=(lon, lat), speedup=20) as sitl:
        sitl.mavsdk_url                     # "tcpout://127.0.0.1:5830" (SERIAL0)
        sitl.measured_speedup               # what it achieved on this machine

Each instance gets a free instance number N (MAVLink on TCP 5760+10N, lock file so
two test processes on one machine never pick the same N), its own scratch
directory (it writes ``eeprom.bin`` and logs there: every start is a fresh
autopilot), and is held by this process's ``subprocess.Popen`` (the SITL exits
by itself if the process that started it goes away). :meth:`SitlProcess.start`
returns once the autopilot itself says it is ready — EKF_STATUS_REPORT with an
absolute position, the pre-arm bit healthy — booting at a high speed-up, then
setting ``SIM_SPEEDUP`` to the one asked for.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from onboard.sim.errors import SimRuntimeError
from onboard.sim.launcher import terminate

BINARY_ENV = "RIVERINE_SITL_BINARY"
#: Where a checkout finds the project's SITL: ``<repo>/../shared/sitl/ardurover``.
DEFAULT_BINARY = Path(__file__).resolve().parents[2].parent / "shared" / "sitl" / "ardurover"
BOOT_SPEEDUP = 30.0
READY_TIMEOUT_S = 120.0
#: Instance numbers tried (ports 5760+10N): away from a user's own -I0.
INSTANCES = range(20, 60)

EKF_POS_HORIZ_ABS, EKF_CONST_POS_MODE, EKF_UNINITIALIZED = 0x10, 0x80, 0x400
PREARM_BIT = 0x10000000

#: Parameters in force from boot (a .parm file given after ArduPilot's own defaults).
#: ``LOG_BACKEND_TYPE 0``: no DataFlash log. Rover opens its log when it arms, and its
#: main loop waits (up to 1 s of simulated time) for the IO thread to open the file;
#: that thread runs on the wall clock, so on a busy machine at a speed-up the wait is
#: often over 0.2 s of simulated time, and Rover's main-loop-lockup check
#: (``Rover::failsafe_check``: no main-loop tick for 0.2 s while armed) disarms at once,
#: silently: STATUSTEXT "Throttle armed" then "Throttle disarmed", nothing else. Seen
#: in 6 of 42 arms with 3 CPU burners (the PM record's MaxT over 200 ms in exactly
#: those); none without the log (``benchmarks/sitl_arm_cycles.py``). The scratch
#: directory, logs and all, is removed at :meth:`SitlProcess.stop` anyway.
BOOT_PARAMS: dict[str, float] = {"LOG_BACKEND_TYPE": 0}


def find_binary() -> Path | None:
    """``$RIVERINE_SITL_BINARY``, else ``../shared/sitl/ardurover`` beside the checkout, if present."""
    env = os.environ.get(BINARY_ENV)
    p = Path(env) if env else DEFAULT_BINARY
    return p if p.is_file() and os.access(p, os.X_OK) else None


def _ports_free(n: int) -> bool:
    base = 5760 + 10 * n
    for port in (base, base + 2, base + 3):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    # SITL's RC input (UDP 5501+10N).
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", 5501 + 10 * n))
        except OSError:
            return False
    return True


def _claim_instance() -> tuple[int, IO[bytes]]:
    for n in INSTANCES:
        lock = open(Path(tempfile.gettempdir()) / f"riverine-sitl-I{n}.lock", "wb")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        if _ports_free(n):
            return n, lock
        lock.close()
    raise SimRuntimeError(f"no free SITL instance number in {INSTANCES.start}..{INSTANCES.stop - 1}")


def wait_until_ready(conn: Any, deadline: float, what: str,
                     proc: subprocess.Popen[bytes] | None = None, output: Any = None) -> None:
    """Until the autopilot on pymavlink ``conn`` says it is ready: EKF absolute position
    (not constant-position mode) and the pre-arm bit healthy."""
    from pymavlink import mavutil

    m = mavutil.mavlink
    ekf_ok = prearm_ok = False
    last_req = 0.0
    while not (ekf_ok and prearm_ok):
        if time.monotonic() > deadline or (proc is not None and proc.poll() is not None):
            raise SimRuntimeError(f"{what} not ready (EKF position {ekf_ok}, pre-arm {prearm_ok})"
                                  f"{': ' + output() if output else ''}")
        if time.monotonic() - last_req > 1.0:
            conn.mav.request_data_stream_send(1, 1, m.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1)
            last_req = time.monotonic()
        msg = conn.recv_match(type=["EKF_STATUS_REPORT", "SYS_STATUS"], blocking=True, timeout=0.5)
        if msg is None:
            continue
        if msg.get_type() == "EKF_STATUS_REPORT":
            f = msg.flags
            ekf_ok = bool(f & EKF_POS_HORIZ_ABS) and not f & (EKF_CONST_POS_MODE | EKF_UNINITIALIZED)
        else:
            prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_BIT)


def wait_url_ready(pymavlink_url: str, timeout_s: float) -> None:
    """Connect to a SITL someone else started and wait until it says it is ready."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(pymavlink_url, source_system=254, source_component=190,
                                      autoreconnect=False, dialect="ardupilotmega")
    try:
        wait_until_ready(conn, time.monotonic() + timeout_s, pymavlink_url)
    finally:
        conn.close()


class SitlProcess:
    """A running ArduPilot SITL; stop it with :meth:`stop` or a ``with`` block."""

    def __init__(self, proc: subprocess.Popen[bytes], instance: int, workdir: Path, lock: IO[bytes],
                 speedup: float) -> None:
        self.proc = proc
        self.instance = instance
        self.workdir = workdir
        self._lock = lock
        self.speedup = speedup
        self.measured_speedup = speedup
        self.boot_wall_s = 0.0
        """Wall seconds from start until the autopilot said it was ready."""

    @property
    def port(self) -> int:
        return 5760 + 10 * self.instance

    @property
    def mavsdk_url(self) -> str:
        return f"tcpout://127.0.0.1:{self.port}"

    @property
    def pymavlink_url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    @classmethod
    def start(
        cls,
        binary: str | os.PathLike[str],
        *,
        home: tuple[float, float],
        speedup: float = 10.0,
        boot_speedup: float = BOOT_SPEEDUP,
        ready_timeout_s: float = READY_TIMEOUT_S,
        params: dict[str, float] | None = None,
        boot_params: dict[str, float] | None = None,
    ) -> SitlProcess:
        """Start a fresh autopilot at ``home`` (lon, lat); return once it says it is ready.

        ``params`` are set once it is ready; ``boot_params`` (over :data:`BOOT_PARAMS`)
        are in force from boot and after a reboot (``{"LOG_BACKEND_TYPE": 1}``: keep
        the DataFlash log, in ``workdir/logs``, at the risk described there)."""
        binary = Path(binary).resolve()
        n, lock = _claim_instance()
        wd = Path(tempfile.mkdtemp(prefix=f"riverine-sitl-I{n}-"))
        ours = wd / "riverine.parm"
        ours.write_text("".join(f"{k} {v:g}\n" for k, v in {**BOOT_PARAMS, **(boot_params or {})}.items()))
        defaults = ",".join([str(binary.parent / f) for f in ("rover.parm", "motorboat.parm")
                             if (binary.parent / f).exists()] + [str(ours)])
        args = [str(binary), "--model", "motorboat", "-I", str(n),
                "--home", f"{home[1]},{home[0]},0,0", "--speedup", f"{boot_speedup:g}",
                "--defaults", defaults]
        out = open(wd / "sitl.out", "wb")
        # Held by this process: the SITL exits on its own when its parent is gone.
        proc = subprocess.Popen(args, cwd=wd, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        out.close()
        self = cls(proc, n, wd, lock, speedup)
        t0 = time.monotonic()
        try:
            self._wait_ready(ready_timeout_s, {**(params or {}), "SIM_SPEEDUP": speedup})
        except BaseException:
            self.stop()
            raise
        self.boot_wall_s = time.monotonic() - t0
        return self

    # -- readiness ----------------------------------------------------------------------

    def _connect(self, deadline: float) -> Any:
        from pymavlink import mavutil

        while True:
            if self.proc.poll() is not None:
                raise SimRuntimeError(f"SITL exited with {self.proc.returncode}: {self.output()}")
            try:
                return mavutil.mavlink_connection(self.pymavlink_url, source_system=254,
                                                  source_component=190, autoreconnect=False,
                                                  dialect="ardupilotmega")
            except OSError:
                if time.monotonic() > deadline:
                    raise SimRuntimeError(f"SITL did not open {self.pymavlink_url}: {self.output()}") from None
                time.sleep(0.1)

    def _wait_ready(self, timeout_s: float, params: dict[str, float]) -> None:
        deadline = time.monotonic() + timeout_s
        conn = self._connect(deadline)
        try:
            wait_until_ready(conn, deadline, f"SITL I{self.instance}", self.proc, self.output)
            for name, value in params.items():
                self._set_param(conn, name, value, deadline)
            self.measured_speedup = self._measure_speed(conn)
        finally:
            conn.close()

    def _set_param(self, conn: Any, name: str, value: float, deadline: float) -> None:
        from pymavlink import mavutil

        while time.monotonic() < deadline:
            conn.mav.param_set_send(1, 1, name.encode(), float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if pv is not None and pv.param_id == name and abs(pv.param_value - value) < 1e-3:
                return
        raise SimRuntimeError(f"SITL I{self.instance}: parameter {name} = {value} not confirmed")

    def _measure_speed(self, conn: Any, wall_s: float = 1.5) -> float:
        """Simulated seconds per wall second, over ``wall_s`` (the machine may be busy)."""
        first: tuple[float, int] | None = None
        last: tuple[float, int] | None = None
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            msg = conn.recv_match(type=["SYS_STATUS", "EKF_STATUS_REPORT", "ATTITUDE", "SYSTEM_TIME"],
                                  blocking=True, timeout=0.5)
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is None:
                continue
            sample = (time.monotonic(), int(boot_ms))
            first = first or sample
            last = sample
        if first is None or last is None or last[0] - first[0] < 0.5:
            return self.speedup
        return max(0.5, (last[1] - first[1]) / 1000.0 / (last[0] - first[0]))

    # -- lifetime -----------------------------------------------------------------------

    def output(self, tail: int = 2000) -> str:
        with contextlib.suppress(OSError):
            return (self.workdir / "sitl.out").read_text(errors="replace")[-tail:]
        return ""

    def stop(self, timeout_s: float = 5.0) -> int:
        terminate(self.proc, timeout_s)
        shutil.rmtree(self.workdir, ignore_errors=True)
        if not self._lock.closed:
            self._lock.close()
        return int(self.proc.returncode)

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
