"""Start the simulator as a subprocess on free ports (the demo, tests, benchmarks).

::

    from onboard.sim.launcher import SimProcess

    with SimProcess.start("tests/data/rhine_ketsch_mannheim_de.geojson", speedup=20) as sim:
        sim.mavsdk_url        # "tcpout://127.0.0.1:PORT" for Mavsdk.add_any_connection
        sim.pymavlink_url     # "tcp:127.0.0.1:PORT" for mavutil.mavlink_connection
        sim.depth_path        # a pty path (symlink) the sounder writes NMEA to
        sim.sidescan_path
        sim.truth_path        # JSON lines, one per sounding
        sim.control("link_drop", seconds=5)      # faults, in simulated seconds
        sim.state()                              # true position, mode, counters

    async with SimProcess.astart(MAP, speedup=20) as sim:   # the same, from asyncio
        await sim.acontrol("gps_loss", seconds=10)

The process is the real ``riverine sim`` (``python -m onboard.sim``), so what
tests exercise is what users run; ``riverine demo`` starts its simulator with it.
Tests choose between it and ArduPilot's SITL with ``tests/support/backends.py``.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from onboard.sim.errors import SimRuntimeError
from onboard.vehicle.urls import parse_endpoint

START_TIMEOUT_S = 30.0


class SimProcess:
    """A running simulator; stop it with :meth:`stop` or a ``with`` block."""

    def __init__(self, proc: subprocess.Popen[bytes], info: dict[str, Any], workdir: Path,
                 own_workdir: bool) -> None:
        self.proc = proc
        self.info = info
        self.workdir = workdir
        self._own_workdir = own_workdir

    # -- construction -------------------------------------------------------------------

    @classmethod
    def start(
        cls,
        map_path: str | os.PathLike[str],
        *,
        speedup: float = 1.0,
        workdir: str | os.PathLike[str] | None = None,
        truth: bool = True,
        home: tuple[float, float] | None = None,
        extra_args: list[str] | tuple[str, ...] = (),
        listen: list[str] | None = None,
        env: dict[str, str] | None = None,
    ) -> SimProcess:
        """Start ``riverine sim`` on free ports; returns once it printed where it is."""
        own = workdir is None
        wd = Path(tempfile.mkdtemp(prefix="riverine-simh-")) if workdir is None else Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
        args = [sys.executable, "-m", "onboard.sim", "--map", str(map_path), "--speedup", str(speedup),
                "--depth-link", str(wd / "depth"), "--sidescan-link", str(wd / "sidescan"),
                "--control", str(wd / "control.sock"),
                # A killed test run must not leave simulators behind (own session).
                "--parent-pid", str(os.getpid())]
        for url in listen or ["tcpin://127.0.0.1:0"]:
            args += ["--listen", url]
        if truth:
            args += ["--truth", str(wd / "truth.jsonl")]
        if home is not None:
            args += ["--home", f"{home[0]},{home[1]}"]
        args += list(extra_args)
        stderr = open(wd / "sim.stderr", "wb")  # handed to the child
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=stderr, env=env,
                                start_new_session=True)
        stderr.close()
        assert proc.stdout is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or proc.poll() is not None:
                break
            r, _, _ = select.select([proc.stdout], [], [], min(left, 0.5))
            if r:
                chunk = os.read(proc.stdout.fileno(), 65536)
                if not chunk:
                    break
                line += chunk
        if not line.endswith(b"\n"):
            proc.kill()
            proc.wait()
            err = (wd / "sim.stderr").read_text(errors="replace")[-2000:]
            raise SimRuntimeError(f"riverine sim did not start within {START_TIMEOUT_S} s: {err}")
        info = json.loads(line.splitlines()[0])
        return cls(proc, info, wd, own)

    @classmethod
    def astart(cls, map_path: str | os.PathLike[str], **kw: Any) -> _AsyncStart:
        """``async with SimProcess.astart(...) as sim``: start without blocking the loop."""
        return _AsyncStart(lambda: cls.start(map_path, **kw))

    # -- where things are ---------------------------------------------------------------

    @property
    def mavsdk_url(self) -> str:
        return str(self.info["mavlink"][0]["client_url"])

    @property
    def pymavlink_url(self) -> str:
        return parse_endpoint(self.mavsdk_url).pymavlink

    @property
    def depth_path(self) -> str:
        return str(self.info["depth"]["path"])

    @property
    def sidescan_path(self) -> str:
        return str(self.info["sidescan"]["path"])

    @property
    def truth_path(self) -> str | None:
        t = self.info.get("truth")
        return None if t is None else str(t)

    @property
    def control_path(self) -> str:
        return str(self.info["control"])

    @property
    def home(self) -> tuple[float, float]:
        lon, lat = self.info["home"]
        return float(lon), float(lat)

    @property
    def speedup(self) -> float:
        return float(self.info["speedup"])

    # -- control ------------------------------------------------------------------------

    def request(self, req: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
        """Send one control request, return the reply (raises on ``ok: false``)."""
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout_s)
            try:
                s.connect(self.control_path)
                s.sendall((json.dumps(req) + "\n").encode())
                buf = b""
                while not buf.endswith(b"\n"):
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
            except (OSError, TimeoutError) as err:
                raise SimRuntimeError(f"control {self.control_path}: {req.get('cmd')}: {err}") from err
        reply: dict[str, Any] = json.loads(buf)
        if not reply.get("ok"):
            raise SimRuntimeError(f"control {req.get('cmd')}: {reply.get('error')}")
        return reply

    def control(self, cmd: str, **kw: Any) -> dict[str, Any]:
        """A fault or query: ``control("link_drop", seconds=5)``; see docs/simulator.md."""
        return self.request({"cmd": cmd, **kw})

    def state(self) -> dict[str, Any]:
        return self.control("state")

    async def acontrol(self, cmd: str, **kw: Any) -> dict[str, Any]:
        return await asyncio.to_thread(self.control, cmd, **kw)

    async def astate(self) -> dict[str, Any]:
        return await asyncio.to_thread(self.state)

    def truth(self) -> list[dict[str, Any]]:
        """Every ground-truth record written so far."""
        if self.truth_path is None or not Path(self.truth_path).exists():
            return []
        out = []
        for line in Path(self.truth_path).read_text().splitlines():
            if line.endswith("}"):
                out.append(json.loads(line))
        return out

    # -- lifetime -----------------------------------------------------------------------

    def stop(self, timeout_s: float = 5.0) -> int:
        terminate(self.proc, timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        if self._own_workdir:
            import shutil

            shutil.rmtree(self.workdir, ignore_errors=True)
        return int(self.proc.returncode)

    def __enter__(self) -> SimProcess:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


class _AsyncStart:
    def __init__(self, starter: Any) -> None:
        self._starter = starter
        self.sim: SimProcess | None = None

    async def __aenter__(self) -> SimProcess:
        sim: SimProcess = await asyncio.to_thread(self._starter)
        self.sim = sim
        return sim

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self.sim is not None:
            await asyncio.to_thread(self.sim.stop)


def terminate(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
    """SIGTERM, and SIGKILL if it is still there after ``timeout_s``; returns the exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)
