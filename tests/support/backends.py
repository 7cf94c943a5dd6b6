"""The vehicle under test, from the simulator or ArduPilot's SITL (tests and benchmarks only).

::

    with backend(MAP, kind="sitl", speedup=20) as b:
        b.mavsdk_url, b.pymavlink_url, b.sim (a SimProcess or None), b.sitl
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

from onboard.sim.errors import SimRuntimeError
from onboard.sim.launcher import SimProcess
from onboard.vehicle.urls import parse_endpoint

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
            from support.sitl import READY_TIMEOUT_S, wait_url_ready

            wait_url_ready(env.pymavlink_url, READY_TIMEOUT_S)  # it may be booting still
            self.backend = env
        elif self.kind == "sitl":
            from onboard.sim.river import River
            from support.sitl import SitlProcess, find_binary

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
