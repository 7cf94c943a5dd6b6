"""The vehicle the executor's acceptance tests fly against (not a test module).

Two backends (``conftest.py`` runs every ``sitl``-marked test on both): the
simulator (``python -m onboard.sim``, a subprocess on a real river map, sped up)
and a real ArduPilot Rover SITL — a fresh one per test, started here from
``../shared/sitl/ardurover`` (or ``$RIVERINE_SITL_BINARY``) at the simulator's
home on the same river, or, with ``RIVERINE_SITL_URL=tcpout://host:port``, one
the user started. Either way the executor talks to it through a
:class:`~support.proxy.LinkProxy`, which is where the faults are injected,
so the same test runs on both: the link drop is the proxy cutting the link, the
operator is another GCS whose MAVLink messages the proxy mixes in (RC to MANUAL
looks the same to the autopilot's mode logic), the reboot is a MAVLink reboot
command, and "nothing was uploaded" is the proxy's count of what the daemon sent.

The serial backends (``sim-serial``, ``sitl-serial``; tests marked ``serial`` as well
as ``sitl``) put the boat's wiring behind the proxy: a pty bridged byte for byte to
it (:class:`~support.proxy.PtyBridge`), which the link opens as
``serial://PATH:921600`` — through its own UART relay, as on the boat.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely.geometry import LineString, Polygon, shape
from shapely.geometry.base import BaseGeometry
from support.proxy import LinkProxy, PtyBridge
from support.sitl import SitlProcess, find_binary

from missions.river.geo import LocalProjection
from onboard.sim.river import River
from onboard.vehicle.link import LinkConfig, VehicleLink
from onboard.vehicle.modes import RoverMode

SITL_URL = os.environ.get("RIVERINE_SITL_URL")
SITL_SPEEDUP = float(os.environ.get("RIVERINE_SITL_SPEEDUP", "1"))
RIVER_MAP = Path(__file__).resolve().parent / "data" / "rhine_ketsch_mannheim_de.geojson"
REPO = Path(__file__).resolve().parents[1]

#: Which backend the current test runs on ("sim", "sitl", "sim-serial" or
#: "sitl-serial"); set by conftest's fixture.
BACKEND_KIND = "sim"
#: The autopilot's UART speed on the serial backends (the config's default, the Pi's).
SERIAL_BAUD = 921600
#: How long a vehicle waits for the autopilot to say it is ready (wall seconds).
READY_TIMEOUT_S = 90.0


def sitl_skip_reason() -> str | None:
    """Why the SITL backend cannot run here (None: it can)."""
    if SITL_URL or find_binary() is not None:
        return None
    return ("no ArduPilot SITL: put ArduPilot's Rover SITL build at ../shared/sitl/ardurover "
            "(beside the checkout, with rover.parm and motorboat.parm), or set "
            "RIVERINE_SITL_BINARY=/path/to/ardurover, or RIVERINE_SITL_URL=tcpout://127.0.0.1:5760 "
            "for one already running")


#: The operator's GCS, as ArduPilot expects it by default (SYSID_MYGCS 255).
OPERATOR_SYSID, OPERATOR_COMPID = 255, 190


@dataclass
class Vehicle:
    host: str
    port: int
    speedup: float
    home_lonlat: tuple[float, float]
    water: BaseGeometry
    """WGS84 (lon, lat) water polygon: the river, or a box around SITL's home."""
    proxy: LinkProxy
    control_path: str | None = None
    is_sim: bool = True
    wp_speed_mps: float = 4.0
    sitl: SitlProcess | None = None
    serial: PtyBridge | None = None
    """On the serial backends: the pty the link opens (its UART), bridged to the proxy."""
    _op: Any = field(default=None, repr=False)

    @property
    def url(self) -> str:
        return self.serial.url if self.serial is not None else self.proxy.url

    def link_config(self, **kw: Any) -> LinkConfig:
        """Link settings scaled to the simulator's speed-up (its heartbeats come faster)."""
        base: dict[str, Any] = {
            "url": self.url,
            "connect_timeout_s": 30.0,
            # Heartbeats come speedup x faster, but a loaded test machine delays callbacks.
            "heartbeat_timeout_s": max(1.0, 3.0 / self.speedup),
            "reconnect_after_s": 3.0,
            "command_timeout_s": 5.0,
            # Rates are in simulated time; keep the wall-time message load modest.
            "rates_hz": {"GLOBAL_POSITION_INT": 2.0, "ATTITUDE": 0.5, "GPS_RAW_INT": 0.5,
                         "SYS_STATUS": 0.5, "MISSION_CURRENT": 2.0},
        }
        base.update(kw)
        return LinkConfig(**base)

    @asynccontextmanager
    async def link(self, **kw: Any) -> AsyncIterator[VehicleLink]:
        """A connected link, with the test's cruise speed set on the autopilot."""
        async with VehicleLink(self.link_config(**kw)) as link:
            self.set_param("WP_SPEED", self.wp_speed_mps)
            await link.gps.next(lambda g: g.has_3d_fix, 60.0, "a 3D fix")
            await link.home.next(lambda _: True, 60.0, "home")
            # The autopilot's own readiness (a cold SITL: EKF not yet using GPS).
            r = await link.wait_ready(READY_TIMEOUT_S)
            assert r.ready, f"autopilot not ready after {READY_TIMEOUT_S:g} s: {r.reason}"
            yield link

    # -- time ------------------------------------------------------------------------

    async def sleep_sim(self, seconds: float) -> None:
        await asyncio.sleep(seconds / self.speedup)

    def wall(self, sim_seconds: float) -> float:
        return sim_seconds / self.speedup

    # -- the operator and faults -------------------------------------------------------

    def _operator(self) -> Any:
        if self._op is None:
            self._op = mavlink.MAVLink(None, srcSystem=OPERATOR_SYSID, srcComponent=OPERATOR_COMPID)
        return self._op

    def operator_command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)
        self.proxy.inject(msg.pack(self._operator()))

    def operator_set_mode(self, custom_mode: int) -> None:
        """What a GCS (or the RC mode switch, as far as the mode logic goes) does."""
        self.operator_command(mavlink.MAV_CMD_DO_SET_MODE, 1, custom_mode)

    def set_param(self, name: str, value: float) -> None:
        msg = mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        self.proxy.inject(msg.pack(self._operator()))

    def reboot(self) -> None:
        """Power-cycle the autopilot (forced with param6, as Rover 4.7 wants, so it works while armed)."""
        self.operator_command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, 20190226)

    def cut_link(self, sim_seconds: float) -> None:
        self.proxy.cut(self.wall(sim_seconds))

    async def truth(self) -> dict[str, Any] | None:
        """The simulator's true state (None on SITL)."""
        if self.control_path is None:
            return None
        r, w = await asyncio.open_unix_connection(self.control_path)
        w.write(b'{"cmd": "state"}\n')
        await w.drain()
        # A query, not a race: a sped-up simulator on a loaded machine answers late
        # (a CI run at a load of 8 took more than 5 s).
        async with asyncio.timeout(30):
            line = await r.readline()
        w.close()
        return dict(json.loads(line))

    # -- plans -------------------------------------------------------------------------

    def plan_doc(
        self,
        *,
        length_m: float = 160.0,
        spacing_m: float = 15.0,
        n_lines: int = 3,
        vertex_step_m: float = 40.0,
    ) -> dict[str, Any]:
        """A lawn-mower plan near home, lines along the river, inside the water."""
        return plan_in_water(self.water, self.home_lonlat, length_m=length_m, spacing_m=spacing_m,
                             n_lines=n_lines, vertex_step_m=vertex_step_m)


def plan_in_water(
    water: BaseGeometry,
    home_lonlat: tuple[float, float],
    *,
    length_m: float,
    spacing_m: float,
    n_lines: int,
    vertex_step_m: float,
) -> dict[str, Any]:
    proj = LocalProjection(*home_lonlat)
    wl = proj.geometry_to_local(water)
    width = spacing_m * (n_lines - 1)
    # The orientation along which the plan's box, offset from home, fits the water best.
    best: tuple[float, float, float] | None = None
    for deg in range(0, 180, 5):
        th = math.radians(deg)
        ux, uy = math.cos(th), math.sin(th)
        vx, vy = -uy, ux
        for off in (-width / 2, 0.0, -width, width / 2):
            corners = [(a * ux + (b + off) * vx, a * uy + (b + off) * vy)
                       for a, b in ((-10, -5), (length_m + 10, -5), (length_m + 10, width + 5), (-10, width + 5))]
            box = Polygon(corners)
            score = box.intersection(wl).area / box.area
            if best is None or score > best[0]:
                best = (score, th, off)
    assert best is not None and best[0] > 0.999, f"no room for a {length_m} m plan near home: {best}"
    _, th, off = best
    ux, uy = math.cos(th), math.sin(th)
    vx, vy = -uy, ux

    def ll(a: float, b: float) -> list[float]:
        lon, lat = proj.to_wgs84(a * ux + (b + off) * vx, a * uy + (b + off) * vy)
        return [float(lat), float(lon)]

    items: list[dict[str, Any]] = []
    roles: list[dict[str, Any]] = []
    lines: list[dict[str, Any]] = []
    nseg = max(1, math.ceil(length_m / vertex_step_m))
    for li in range(n_lines):
        b = li * spacing_m
        first = len(items)
        for s in range(nseg + 1):
            a = length_m * s / nseg if li % 2 == 0 else length_m * (1 - s / nseg)
            lat, lon = ll(a, b)
            items.append({"type": "SimpleItem", "autoContinue": True, "command": 16,
                          "doJumpId": len(items) + 1, "frame": 3,
                          "params": [0, 0, 0, None, lat, lon, 0], "Altitude": 0,
                          "AltitudeMode": 1, "AMSLAltAboveTerrain": None})
            roles.append({"role": ("transit" if li == 0 else "turn"), "line": None} if s == 0
                         else {"role": "survey", "line": li})
        lines.append({"id": li, "first_item": first, "last_item": len(items) - 1, "length_m": length_m})
    # Geofence: the water near the plan (the whole reach would be a needlessly big ring).
    near = wl.intersection(LineString([(0, 0), (ux * length_m, uy * length_m)]).buffer(length_m))
    near = max(getattr(near, "geoms", [near]), key=lambda g: g.area)
    near_ll = proj.geometry_to_wgs84(near.simplify(1.0))
    polygons = [{"version": 1, "inclusion": True,
                 "polygon": [[lat, lon] for lon, lat in list(near_ll.exterior.coords)[:-1]]}]
    polygons += [{"version": 1, "inclusion": False, "polygon": [[lat, lon] for lon, lat in list(r.coords)[:-1]]}
                 for r in near_ll.interiors]
    return {
        "fileType": "Plan", "version": 1, "groundStation": "Riverine",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 11, "cruiseSpeed": 4.0,
                    "hoverSpeed": 4.0, "plannedHomePosition": [home_lonlat[1], home_lonlat[0], 0],
                    "items": items},
        "geoFence": {"version": 2, "circles": [], "polygons": polygons},
        "rallyPoints": {"version": 2, "points": []},
        "riverine": {"format_version": 1, "software": "tests", "created_utc": "2026-12-14T01:00:00Z",
                     "pattern": "lcover",
                     "parameters": {"spacing_m": spacing_m, "footprint_m": spacing_m, "margin_m": 5,
                                    "start_lonlat": list(home_lonlat), "end_lonlat": None,
                                    "end_behaviour": "far_end"},
                     "map": {"source": RIVER_MAP.name, "sha256": "", "kind": "polygon", "crs": "",
                             "attribution": "OpenStreetMap contributors, ODbL 1.0"},
                     "items": roles, "lines": lines, "metrics": {}},
    }


@asynccontextmanager
async def vehicle(tmp_path: Path, *, speedup: float = 20.0, current_mps: float = 0.5,
                  wp_speed_mps: float = 4.0) -> AsyncIterator[Vehicle]:
    """Start the simulator (or a SITL) behind a sniffing proxy; yields a :class:`Vehicle`
    (on the serial backends, one whose link goes through a pty bridged to the proxy)."""
    async with _vehicle(tmp_path, speedup=speedup, current_mps=current_mps,
                        wp_speed_mps=wp_speed_mps) as v:
        if not BACKEND_KIND.endswith("-serial"):
            yield v
            return
        async with PtyBridge("127.0.0.1", v.proxy.port, str(tmp_path / "autopilot-uart"),
                             baud=SERIAL_BAUD) as bridge:
            v.serial = bridge
            yield v


@asynccontextmanager
async def _vehicle(tmp_path: Path, *, speedup: float, current_mps: float,
                   wp_speed_mps: float) -> AsyncIterator[Vehicle]:
    sitl_kind = BACKEND_KIND.startswith("sitl")
    if sitl_kind and not SITL_URL:
        binary = find_binary()
        assert binary is not None, sitl_skip_reason()
        home = sim_home()
        sitl = await asyncio.to_thread(SitlProcess.start, binary, home=home, speedup=speedup)
        try:
            async with LinkProxy("127.0.0.1", sitl.port, sniff=True) as proxy:
                # Budgets follow what the SITL achieves on this machine, not what was asked.
                v = Vehicle("127.0.0.1", sitl.port, min(speedup, sitl.measured_speedup), home,
                            _river_water(), proxy, is_sim=False, wp_speed_mps=wp_speed_mps, sitl=sitl)
                yield v
        finally:
            await asyncio.to_thread(sitl.stop)
        return
    if sitl_kind:
        assert SITL_URL is not None
        host, port = SITL_URL.split("://", 1)[1].rsplit(":", 1)
        async with LinkProxy(host, int(port), sniff=True) as proxy:
            v = Vehicle(host, int(port), SITL_SPEEDUP, (0.0, 0.0), Polygon(), proxy, is_sim=False)
            home = await _sitl_home(proxy)
            v.home_lonlat = home
            v.water = _box_around(home, 1500.0)
            v.wp_speed_mps = wp_speed_mps
            yield v
        return
    control = str(tmp_path / "sim-control.sock")
    # The simulator's stderr is kept: if it dies mid-test, its traceback is printed below.
    err_path = tmp_path / "sim.err"
    err_file = await asyncio.to_thread(err_path.open, "w")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "onboard.sim", "--map", str(RIVER_MAP), "--listen", "tcpin://127.0.0.1:0",
        "--speedup", str(speedup), "--current", str(current_mps), "--control", control,
        stdout=subprocess.PIPE, stderr=err_file, cwd=str(tmp_path),
    )
    err_file.close()  # the child has its own descriptor
    try:
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), 30)
        info = json.loads(line)
        host, port = info["mavlink"][0]["client_url"].split("://", 1)[1].rsplit(":", 1)
        water = _river_water()
        async with LinkProxy(host, int(port), sniff=True) as proxy:
            v = Vehicle(host, int(port), speedup, tuple(info["home"]), water, proxy, control)
            v.wp_speed_mps = wp_speed_mps
            yield v
    finally:
        died = proc.returncode
        await reap(proc, terminate=True)
        if died is not None:
            tail = (await asyncio.to_thread(err_path.read_text, errors="replace"))[-4000:]
            print(f"the simulator died during the test (exit {died}):\n{tail}", file=sys.stderr)


async def reap(proc: asyncio.subprocess.Process, *, terminate: bool = False) -> None:
    """End a child (SIGTERM then SIGKILL, or SIGKILL at once) and read its stdout to the end:
    a pipe left unread keeps asyncio's transport open until it is collected after the loop
    closed ("Event loop is closed" in ``__del__``)."""
    if proc.returncode is None:
        if terminate:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 5)
            except TimeoutError:
                proc.kill()
        else:
            proc.kill()
        await proc.wait()
    if proc.stdout is not None:
        with contextlib.suppress(TimeoutError, OSError):
            await asyncio.wait_for(proc.stdout.read(), 5)


@functools.cache
def sim_home() -> tuple[float, float]:
    """(lon, lat) where the simulator puts its boat on the test river: the SITL starts there too."""
    river = River.load(RIVER_MAP)
    lon, lat = river.proj.to_wgs84(*river.nearest_water_start())
    return float(lon), float(lat)


@functools.cache
def _river_water() -> BaseGeometry:
    with RIVER_MAP.open() as f:
        return shape(json.load(f)["features"][0]["geometry"])


def _box_around(home: tuple[float, float], half_m: float) -> BaseGeometry:
    proj = LocalProjection(*home)
    box = Polygon([(-half_m, -half_m), (half_m, -half_m), (half_m, half_m), (-half_m, half_m)])
    return proj.geometry_to_wgs84(box)


async def _sitl_home(proxy: LinkProxy) -> tuple[float, float]:
    """Where this test's plans go on a SITL the user started and earlier tests flew: home
    is made where the boat now is (it may have moved far and hold an old mission)."""
    async with VehicleLink(LinkConfig(url=proxy.url, connect_timeout_s=30)) as link:
        r = await link.wait_ready(READY_TIMEOUT_S)  # a cold SITL: home needs a position
        assert r.ready, f"autopilot not ready after {READY_TIMEOUT_S:g} s: {r.reason}"
        hb = await link.heartbeat.next(lambda _: True, 10.0, "HEARTBEAT")
        if hb.armed:  # what an earlier test left running (an RTL, a mission)
            await link.set_mode(RoverMode.HOLD)
            await link.disarm()
        await link.command_long(mavlink.MAV_CMD_DO_SET_HOME, 1, what="set home here")
        asked = time.monotonic_ns()
        await link.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                                what="request HOME_POSITION")
        home = await link.home.next(lambda h: h.t_mono_ns > asked, 10.0, "the new HOME_POSITION from SITL")
    return home.lon_deg, home.lat_deg
