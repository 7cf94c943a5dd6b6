"""Start the simulator from tests and benchmarks: a subprocess on free ports.

::

    from onboard.sim.harness import SimProcess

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
tests exercise is what users run.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from onboard.sim.errors import SimRuntimeError
from onboard.sim.procs import terminate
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


SITL_ENV = "RIVERINE_SITL_URL"


def mavsdk_to_pymavlink(url: str) -> str:
    """``tcpout://H:P`` -> ``tcp:H:P`` and friends (pymavlink spells URLs its own way)."""
    try:
        return parse_endpoint(url).pymavlink
    except ValueError as err:
        raise ValueError(f"{url!r}: {err}") from err


class Backend:
    """The vehicle under test: the simulator, a SITL started here, or one at ``RIVERINE_SITL_URL``."""

    def __init__(self, mavsdk_url: str, sim: SimProcess | None, *, sitl: Any = None,
                 speedup: float = 1.0) -> None:
        self.mavsdk_url = mavsdk_url
        self.pymavlink_url = mavsdk_to_pymavlink(mavsdk_url)
        self.sim = sim
        self.sitl = sitl
        self.speedup = sim.speedup if sim is not None else speedup
        """Simulated seconds per wall second: what a SITL achieved here, not what was asked."""

    @property
    def is_sim(self) -> bool:
        return self.sim is not None

    @classmethod
    def from_env(cls) -> Backend | None:
        url = os.environ.get(SITL_ENV)
        return cls(url, None, speedup=float(os.environ.get("RIVERINE_SITL_SPEEDUP", "1"))) if url else None


class _BackendContext:
    def __init__(self, map_path: str | os.PathLike[str], kw: dict[str, Any], kind: str) -> None:
        self.map_path = map_path
        self.kw = kw
        self.kind = kind
        self.backend: Backend | None = None

    def __enter__(self) -> Backend:
        env = Backend.from_env() if self.kind == "sitl" else None
        if env is not None:
            from onboard.sim.sitl import READY_TIMEOUT_S, wait_url_ready

            wait_url_ready(env.pymavlink_url, READY_TIMEOUT_S)  # it may be booting still
            self.backend = env
        elif self.kind == "sitl":
            from onboard.sim.river import River
            from onboard.sim.sitl import SitlProcess, find_binary

            binary = find_binary()
            if binary is None:
                raise SimRuntimeError("no ArduPilot SITL (../shared/sitl/ardurover or $RIVERINE_SITL_BINARY)")
            river = River.load(Path(self.map_path))
            lon, lat = river.proj.to_wgs84(*river.nearest_water_start())
            home = (float(lon), float(lat))
            sitl = SitlProcess.start(binary, home=home, speedup=float(self.kw.get("speedup", 10.0)))
            self.backend = Backend(sitl.mavsdk_url, None, sitl=sitl,
                                   speedup=min(float(self.kw.get("speedup", 10.0)), sitl.measured_speedup))
        else:
            sim = SimProcess.start(self.map_path, **self.kw)
            self.backend = Backend(sim.mavsdk_url, sim)
        return self.backend

    def __exit__(self, *exc: Any) -> None:
        if self.backend is not None and self.backend.sim is not None:
            self.backend.sim.stop()
        if self.backend is not None and self.backend.sitl is not None:
            self.backend.sitl.stop()

    async def __aenter__(self) -> Backend:
        return await asyncio.to_thread(self.__enter__)

    async def __aexit__(self, *exc: Any) -> None:
        await asyncio.to_thread(self.__exit__)


def backend(map_path: str | os.PathLike[str], *, kind: str = "sim", **kw: Any) -> _BackendContext:
    """``with backend(MAP, kind="sitl", speedup=20) as b``: ``kind="sim"`` starts
    ``riverine sim`` on free ports; ``kind="sitl"`` a fresh ArduPilot SITL at the
    map's home (or uses ``RIVERINE_SITL_URL`` when set)."""
    return _BackendContext(map_path, kw, kind)
