"""The simulator's main loop: one clock, one event order, one asyncio loop.

Work is event-driven on the simulated clock: the loop advances the boat's physics
exactly to the time of the next event (a GPS solution, a sounding, a sentence's
last byte, a due MAVLink stream, a fault), runs it, and sleeps until the wall
instant of the next one (at most 200 ms, at least 2 ms so that high speed-ups
batch their events). At 1x a typical session wakes 20-40 times a second.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import os
import shutil
import signal
import sys
import tempfile
import termios
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from onboard.common.signals import on_signals
from onboard.sensors import registry as sensor_kinds
from onboard.sim.bathymetry import Bathymetry, Hydro, HydroSettings
from onboard.sim.clock import SimClock
from onboard.sim.endpoint import MavlinkEndpoint
from onboard.sim.errors import SimConfigError
from onboard.sim.mavlink_io import Channel, Transports
from onboard.sim.modes import MANUAL
from onboard.sim.physics import Boat, BoatLimits, BoatState
from onboard.sim.river import River
from onboard.sim.sensors import Gauges, Sidescan, Sounder, Twin, World
from onboard.sim.serialport import open_device
from onboard.sim.vehicle import Vehicle

log = logging.getLogger(__name__)

PHYSICS_STEP_S = 0.05  # simulated seconds per physics step (Rover's loop is 50 Hz)
GPS_PERIOD_S = 0.2  # 5 Hz
# Physics catches up at the next event. A command arriving in between acts from the
# previous physics step on, at most 200 ms simulated early: below a boat's reaction.
MAX_SLEEP_S = 0.2
MIN_SLEEP_S = 0.002
#: The most wall time one pass spends catching up before it serves its sockets and
#: ptys: it ran up to 10,000 events at once, and at 60x on a starved two-core machine
#: that left MAVLink and the ptys silent for seconds (14 s in a CI demo, whose five
#: mission uploads timed out).
CATCH_UP_SLICE_S = 0.02

FAULTS = ("link_drop", "gps_loss", "gps_restore", "mode_manual", "battery_failsafe", "reboot",
          "sounder_silent", "sounder_garbage", "sounder_hangup", "sounder_plug", "sidescan_stop",
          "sidescan_start", "sidescan_hangup", "sidescan_plug", "uart_hangup", "uart_plug",
          "uart_baud")


@dataclass
class SimConfig:
    map_path: str
    listen: list[str] = field(default_factory=lambda: ["tcpin://127.0.0.1:5760"])
    speedup: float = 1.0
    depth_link: str | None = None
    sidescan_link: str | None = None
    truth: str | None = None
    home: tuple[float, float] | None = None  # lon, lat
    control: str | None = None
    seed: int = 0
    depth_baud: int = 4800
    depth_rate_hz: float = 5.0
    depth_latency_s: float = 0.05
    depth_noise_m: float = 0.02
    draft_m: float = 0.2
    current_mps: float = 0.5
    wind: tuple[float, float] = (0.0, 0.0)  # speed m/s, direction it blows FROM, degrees
    gps_noise_m: float = 0.3
    max_speed_mps: float = 5.0
    faults: list[str] = field(default_factory=list)  # NAME@T[:ARG]
    parent_pid: int | None = None  # exit when this process is no longer our parent
    mission_capacity: int | None = None  # None: vehicle.MAX_MISSION_ITEMS (724, DEFAULT_CAPACITY)
    storage_delay_s: float = 3.0  # mission uploads refused this long after boot
    #: The hydrographic truths (lever arm, water level, sound speed, attitude, GNSS
    #: heights); None: the simulator as before them. Its draft_m is the sounder's.
    hydro: HydroSettings | None = None
    gauges_dir: str | None = None  # write gauge CSVs here (needs hydro)
    gauge_interval_s: float = 60.0
    #: Further sensors, ``KIND:PATH``: the twin of a registered sensor kind
    #: (``onboard/sensors``) writing to a pty published at PATH (or a port or URL).
    twins: list[str] = field(default_factory=list)


@dataclass(order=True)
class Scheduled:
    t: float
    name: str = field(compare=False)
    arg: float | None = field(compare=False, default=None)


def parse_fault(spec: str) -> Scheduled:
    """``NAME@T[:ARG]`` -> a fault at simulated time T (s) with an optional argument."""
    name, _, rest = spec.partition("@")
    if name not in FAULTS or not rest:
        raise SimConfigError(f"--fault {spec!r}: expected NAME@T[:ARG] with NAME one of {', '.join(FAULTS)}")
    t_s, _, arg_s = rest.partition(":")
    try:
        return Scheduled(float(t_s), name, float(arg_s) if arg_s else None)
    except ValueError as err:
        raise SimConfigError(f"--fault {spec!r}: T and ARG must be numbers") from err


def _twins_checked(cfg: SimConfig) -> SimConfig:
    """``cfg``, once every ``--twin`` names a registered sensor kind."""
    unknown = [t for t in cfg.twins if t.partition(":")[0] not in sensor_kinds.names()]
    if unknown:
        raise SimConfigError(f"--twin {unknown[0]!r}: no sensor kind {unknown[0].partition(':')[0]!r};"
                             f" known: {', '.join(sensor_kinds.names())}")
    return cfg


class Simulator:
    def __init__(self, cfg: SimConfig, clock: SimClock | None = None) -> None:
        self.cfg = _twins_checked(cfg)  # before any device is opened
        self.clock = clock if clock is not None else SimClock(cfg.speedup)
        self.river = _load_river(cfg.map_path, cfg.current_mps)
        self.bathy = Bathymetry(self.river, cfg.seed)
        proj = self.river.proj
        hx: float
        hy: float
        if cfg.home is not None:
            ax, ay = proj.to_local(*cfg.home)
            hx, hy = float(ax), float(ay)
            if not bool(self.river.field.is_wet(hx, hy)):
                raise SimConfigError(f"--home {cfg.home[0]},{cfg.home[1]}: not on the water of {cfg.map_path}")
        else:
            hx, hy = self.river.nearest_water_start()
        fx = self.river.field.sample_scalar(self.river.field.flow_x, hx, hy)
        fy = self.river.field.sample_scalar(self.river.field.flow_y, hx, hy)
        heading = math.atan2(fx, fy) if math.isfinite(fx) and math.hypot(fx, fy) > 0 else 0.0
        wind_speed, wind_from = cfg.wind
        # Wind blowing FROM a direction pushes TOWARDS the opposite one.
        we = -wind_speed * math.sin(math.radians(wind_from))
        wn = -wind_speed * math.cos(math.radians(wind_from))
        field_ = self.river.field
        self.boat = Boat(
            BoatState(hx, hy, heading),
            BoatLimits(max_speed_mps=cfg.max_speed_mps),
            current=self.river.current if cfg.current_mps > 0 else None,
            wet=lambda x, y: bool(field_.is_wet(x, y)),
            wind_east_mps=we, wind_north_mps=wn,
            # Tied up at the launch point until first armed (crews hold the boat).
            moored=True,
        )

        def to_lonlat(x: float, y: float) -> tuple[float, float]:
            lon, lat = proj.to_wgs84(x, y)
            return float(lon), float(lat)

        def to_xy(lon: float, lat: float) -> tuple[float, float]:
            x, y = proj.to_local(lon, lat)
            return float(x), float(y)

        self.to_lonlat = to_lonlat
        self.vehicle = Vehicle(self.clock, self.boat, to_lonlat, to_xy, gps_noise_m=cfg.gps_noise_m,
                               seed=cfg.seed, speed_of=self.boat.current_estimate)
        if cfg.mission_capacity is not None:
            self.vehicle.max_mission_items = cfg.mission_capacity
        self.vehicle.set_storage_delay(cfg.storage_delay_s)
        self.mavlink = MavlinkEndpoint(self.vehicle)
        self.transports = Transports(self._on_message, self.mavlink.add_link, self.mavlink.remove_link)
        self.tmpdir = Path(tempfile.mkdtemp(prefix="riverine-sim-"))
        self.truth_file: IO[str] | None = open(cfg.truth, "a", encoding="utf-8") if cfg.truth else None
        self.depth_dev = open_device(cfg.depth_link or str(self.tmpdir / "depth"), cfg.depth_baud)
        self.sidescan_dev = open_device(cfg.sidescan_link or str(self.tmpdir / "sidescan"), 9600)
        self.sounder = Sounder(self.depth_dev, self.clock, baud=cfg.depth_baud, rate_hz=cfg.depth_rate_hz,
                               latency_s=cfg.depth_latency_s, draft_m=cfg.draft_m,
                               noise_m=cfg.depth_noise_m, truth=self.truth_file, seed=cfg.seed,
                               boot_ms_of=self.vehicle.time_boot_ms)
        self.sidescan = Sidescan(self.sidescan_dev, self.clock)
        self.twins: list[tuple[str, Any, Twin]] = [self._twin(spec) for spec in cfg.twins]
        self.hydro: Hydro | None = None
        self.gauges: Gauges | None = None
        if cfg.hydro is not None:
            self.hydro = Hydro(self.bathy, cfg.hydro)
            self.vehicle.hydro = self.hydro
            self.sounder.draft_m = cfg.hydro.draft_m
            self.sounder.temperature_c = cfg.hydro.water_temperature_c
            if cfg.gauges_dir is not None:
                hydro = self.hydro
                self.gauges = Gauges(cfg.gauges_dir, self.clock, hydro.gauges(),
                                     lambda s, t: float(hydro.level_at_chainage(s, t)),
                                     cfg.gauge_interval_s)
        self.control_path = cfg.control or str(self.tmpdir / "control.sock")
        self.faults: list[Scheduled] = sorted(parse_fault(f) for f in cfg.faults)
        self.t_phys = 0.0
        self.next_gps = 0.0
        self.stop_event = asyncio.Event()
        self.wakeups = 0
        self.behind_passes = 0  # passes cut short while catching up (a busy machine)
        self._server: asyncio.AbstractServer | None = None
        self._tasks: set[asyncio.Task[Any]] = set()

    # -- wiring -------------------------------------------------------------------------

    def _on_message(self, ch: Channel, msg: Any) -> None:
        self.mavlink.handle(ch, msg)

    def advance(self, t: float) -> None:
        while self.t_phys < t - 1e-9:
            dt = min(PHYSICS_STEP_S, t - self.t_phys)
            cmd = self.vehicle.update(self.t_phys + dt, dt)
            self.boat.step(dt, cmd)
            self.t_phys += dt

    def next_event(self) -> float:
        t = min(self.next_gps, self.sounder.next_time(), self.sidescan.next_time(), self.mavlink.next_stream_time())
        if self.faults:
            t = min(t, self.faults[0].t)
        if self.gauges is not None:
            t = min(t, self.gauges.next_time())
        return min([t, *(tw.next_time() for _n, _d, tw in self.twins)])

    def run_due(self, t: float, until_wall: float = math.inf) -> bool:
        """Run every event due at or before ``t``, in time order, physics kept exact.

        Stops early, physics at the last event run, once ``time.monotonic()`` passes
        ``until_wall``; returns whether it reached ``t``. A pass runs at least one due
        event, so a process descheduled past its slice before the first one still moves
        on (it ran none, once, in a CI run beside another).
        """
        ran = False
        while True:
            te = self.next_event()
            if te > t:
                break
            if ran and time.monotonic() > until_wall:
                return False
            ran = True
            self.clock.advance_to(te)
            self.advance(te)
            if self.next_gps <= te:
                self.vehicle.gps_tick(te, GPS_PERIOD_S)
                self.next_gps = te + GPS_PERIOD_S
            if self.sounder.next_sounding <= te:
                self._sound(te)
            if self.gauges is not None and self.gauges.next_row <= te:
                self.gauges.write(te)
            if self.sounder.next_mtw <= te:
                self.sounder.mtw(te)
            self.sounder.flush_due(te)
            if self.sidescan.next_status <= te:
                self.sidescan.status(te)
            self.sidescan.flush_due(te)
            for _name, _dev, twin in self.twins:
                if twin.next_time() <= te:
                    twin.run_due(te, self._world(te))
            while self.faults and self.faults[0].t <= te:
                f = self.faults.pop(0)
                self.inject(f.name, f.arg)
            self.mavlink.periodic(te)
        self.clock.advance_to(t)
        self.advance(t)
        return True

    def _twin(self, spec: str) -> tuple[str, Any, Twin]:
        name, _, link = spec.partition(":")
        dev = open_device(link or str(self.tmpdir / name), 4800)
        return name, dev, sensor_kinds.get(name).twin(dev, self.clock)

    def _world(self, t: float) -> World:
        s = self.boat.state
        lon, lat = self.to_lonlat(s.x, s.y)
        return World(t, lon, lat, float(self.bathy.depth(s.x, s.y)), self.sounder.temperature_c)

    def _sound(self, t: float) -> None:
        s = self.boat.state
        lon, lat = self.to_lonlat(s.x, s.y)
        h = self.hydro
        if h is None:
            self.sounder.sound(t, s.x, s.y, lon, lat, float(self.bathy.depth(s.x, s.y)))
            return
        # The antenna is the boat's position; the sounder measures at the transducer.
        tr = h.transducer(t, s.x, s.y, s.heading_rad)
        tx, ty = tr["x"], tr["y"]
        depth = float(h.depth(tx, ty, t))
        tlon, tlat = self.to_lonlat(tx, ty)
        level = float(h.water_level(tx, ty, t))
        bed = float(h.bed_elevation(tx, ty))
        extra = {
            "transducer_x_m": round(tx, 4), "transducer_y_m": round(ty, 4),
            "transducer_lon": round(tlon, 10), "transducer_lat": round(tlat, 10),
            "transducer_below_waterline_m": round(tr["below_waterline"], 5),
            "roll_deg": round(math.degrees(tr["roll"]), 5), "pitch_deg": round(math.degrees(tr["pitch"]), 5),
            "heading_deg": round(math.degrees(s.heading_rad) % 360.0, 5),
            "water_level_m": round(level, 5) if math.isfinite(level) else None,
            "bed_elevation_m": round(bed, 5) if math.isfinite(bed) else None,
            "chainage_m": _finite(float(h.chainage(tx, ty))),
            "true_sound_speed_mps": round(h.settings.true_sound_speed_mps, 4),
            "range_factor": round(h.settings.range_factor, 8),
            "antenna_ellipsoid_height_m": round(h.antenna_ellipsoid_height(t, s.x, s.y), 5),
        }
        self.sounder.sound(t, s.x, s.y, lon, lat, depth, range_m=depth - tr["below_waterline"],
                           range_factor=h.settings.range_factor, extra=extra)

    # -- faults -------------------------------------------------------------------------

    def inject(self, name: str, arg: float | None = None) -> dict[str, Any]:
        """Apply a fault now; ``arg`` is a duration in simulated seconds where one applies."""
        t = self.clock.now()
        dur = math.inf if arg is None else float(arg)
        log.info("fault %s (%s) at t=%.2f", name, arg, t)
        if name == "link_drop":
            self.vehicle.faults.link_down_until = t + (dur if arg is not None else 10.0)
        elif name == "gps_loss":
            self.vehicle.faults.gps_lost_until = t + dur
        elif name == "gps_restore":
            self.vehicle.faults.gps_lost_until = -1.0
        elif name == "mode_manual":
            self.vehicle.set_mode(MANUAL, "operator")
        elif name == "battery_failsafe":
            self.vehicle.faults.battery_low = True
        elif name == "reboot":
            self.vehicle.reboot()
        elif name == "sounder_silent":
            self.sounder.silent_until = t + dur
        elif name == "sounder_garbage":
            self.sounder.garbage_until = t + dur
        elif name == "sounder_hangup":
            self.depth_dev.hangup()
            if arg is not None:
                self.faults.append(Scheduled(t + dur, "sounder_plug"))
                self.faults.sort()
        elif name == "sounder_plug":
            self.depth_dev.plug()
        elif name == "sidescan_stop":
            self.sidescan.stop_recording(int(arg or 0))
        elif name == "sidescan_start":
            self.sidescan.errors = 0
            self.sidescan.start_recording(t)
        elif name == "sidescan_hangup":
            self.sidescan_dev.hangup()
            if arg is not None:
                self.faults.append(Scheduled(t + dur, "sidescan_plug"))
                self.faults.sort()
        elif name == "sidescan_plug":
            self.sidescan_dev.plug()
        elif name in ("uart_hangup", "uart_plug", "uart_baud"):
            # The autopilot's serial MAVLink ports (--listen serial://...): the cable
            # pulled (and put back after ARG s), put back, or the port's speed set to ARG.
            if not self.transports.serial:
                return {"ok": False, "error": f"fault {name}: no serial:// MAVLink port (--listen)"}
            if name == "uart_baud" and (arg is None or getattr(termios, f"B{int(arg)}", None) is None):
                return {"ok": False, "error": f"fault uart_baud: needs a standard baud rate, got {arg}"}
            for pl in self.transports.serial:
                if name == "uart_hangup":
                    pl.hangup()
                elif name == "uart_plug":
                    pl.plug()
                elif arg is not None:
                    pl.set_baud(int(arg))
            if name == "uart_hangup" and arg is not None:
                self.faults.append(Scheduled(t + dur, "uart_plug"))
                self.faults.sort()
        else:
            raise SimConfigError(f"fault {name!r}: unknown; one of {', '.join(FAULTS)}")
        return {"ok": True, "fault": name, "t_sim_s": round(t, 3)}

    # -- control socket -----------------------------------------------------------------

    async def _control_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while True:
                line = await reader.readline()
                if not line:
                    break
                writer.write((json.dumps(self.control(line)) + "\n").encode())
                await writer.drain()
        except (ConnectionError, OSError) as err:
            log.debug("control client: %s", err)
        except ValueError as err:  # a line over the stream limit (64 KiB): drop the client
            log.warning("control client: %s", err)
        finally:
            writer.close()

    def control(self, line: bytes) -> dict[str, Any]:
        try:
            req = json.loads(line)
            if not isinstance(req, dict) or not isinstance(req.get("cmd"), str):
                raise ValueError("expected an object with a string 'cmd'")
        except ValueError as err:
            return {"ok": False, "error": f"bad request: {err}"}
        cmd = req["cmd"]
        if cmd == "state":
            return {"ok": True, **self.state()}
        if cmd == "at":
            # {"cmd": "at", "t_sim_s": 120, "fault": "link_drop", "seconds": 5}
            try:
                f = Scheduled(float(req["t_sim_s"]), str(req["fault"]), _opt_float(req.get("seconds")))
            except (KeyError, TypeError, ValueError) as err:
                return {"ok": False, "error": f"at: {err}"}
            if f.name not in FAULTS:
                return {"ok": False, "error": f"unknown fault {f.name!r}"}
            self.faults.append(f)
            self.faults.sort()
            return {"ok": True, "scheduled": f.name, "t_sim_s": f.t}
        if cmd not in FAULTS:
            return {"ok": False, "error": f"unknown cmd {cmd!r}; one of state, at, {', '.join(FAULTS)}"}
        try:
            seconds = _opt_float(req.get("seconds"))
            if req.get("wall_seconds") is not None:
                seconds = float(req["wall_seconds"]) * self.clock.speedup
            if cmd == "uart_baud" and req.get("baud") is not None:
                seconds = float(int(req["baud"]))
            if cmd == "sidescan_stop" and req.get("errors") is not None:
                seconds = float(int(str(req["errors"]), 16))
        except (TypeError, ValueError) as err:
            return {"ok": False, "error": f"{cmd}: seconds: {err}"}
        return self.inject(cmd, seconds)

    def state(self) -> dict[str, Any]:
        s = self.mavlink.snapshot()
        s.update({
            "depth_m": _finite(float(self.bathy.depth(self.boat.state.x, self.boat.state.y))),
            "sounder": {"present": self.depth_dev.present, "mode": self.sounder.mode(self.clock.now()),
                        "soundings": self.sounder.seq, "sent": self.sounder.sent,
                        "suppressed": self.sounder.suppressed,
                        "overflow_dropped": self.sounder.wire.dropped_sentences,
                        "bytes_written": self.depth_dev.bytes_written,
                        "bytes_dropped": self.depth_dev.bytes_dropped},
            "sidescan": {"present": self.sidescan_dev.present, "recording": self.sidescan.recording,
                         "file": self.sidescan.file, "errors": f"{self.sidescan.errors:02X}"},
            "mavlink": [{"name": c.name, "sent": c.sent, "received": c.received, "dropped": c.dropped,
                         "skipped": c.skipped}
                        for ep in self.transports.endpoints for c in ep.channels],
            "uart": [{"path": pl.dev.path, "present": pl.dev.present, "baud": pl.baud,
                      "bytes_written": pl.dev.bytes_written, "bytes_dropped": pl.dev.bytes_dropped,
                      "garbled": pl.garbled} for pl in self.transports.serial],
            "wakeups": self.wakeups,
            "behind_passes": self.behind_passes,
        })
        if self.hydro is not None:
            b, t = self.boat.state, self.clock.now()
            tr = self.hydro.transducer(t, b.x, b.y, b.heading_rad)
            tlon, tlat = self.to_lonlat(tr["x"], tr["y"])
            s["hydro"] = {
                "water_level_m": _finite(float(self.hydro.water_level(tr["x"], tr["y"], t))),
                "bed_elevation_m": _finite(float(self.hydro.bed_elevation(tr["x"], tr["y"]))),
                "stage_rise_m": round(float(self.hydro.settings.stage_rise(t)), 4),
                "transducer": [round(tlon, 9), round(tlat, 9)],
                "roll_deg": round(math.degrees(tr["roll"]), 3),
                "pitch_deg": round(math.degrees(tr["pitch"]), 3),
            }
        return s

    # -- main ---------------------------------------------------------------------------

    async def start(self) -> dict[str, Any]:
        endpoints = [await self.transports.open(u) for u in self.cfg.listen]
        _unlink_quietly(self.control_path)
        self._server = await asyncio.start_unix_server(self._control_client, path=self.control_path)
        home_lon, home_lat = self.to_lonlat(self.boat.state.x, self.boat.state.y)
        return {
            "event": "started",
            "pid": os.getpid(),
            "mavlink": [{"url": ep.url, "client_url": ep.client_url} for ep in endpoints],
            "depth": {"path": self.depth_dev.path, "baud": self.cfg.depth_baud,
                      "rate_hz": self.cfg.depth_rate_hz, "latency_s": self.cfg.depth_latency_s,
                      "pty": getattr(self.depth_dev, "slave_name", None)},
            "sidescan": {"path": self.sidescan_dev.path, "pty": getattr(self.sidescan_dev, "slave_name", None)},
            "twins": {name: {"path": dev.path, "pty": getattr(dev, "slave_name", None)}
                      for name, dev, _t in self.twins},
            "control": self.control_path,
            "truth": self.cfg.truth,
            "home": [round(home_lon, 8), round(home_lat, 8)],
            "speedup": self.cfg.speedup,
            "map": self.cfg.map_path,
            "utc0": self.clock.utc0,
            "mono0_ns": self.clock.mono_ns_of(0.0),
            "bathymetry": self.bathy.describe(),
            "hydro": None if self.hydro is None else {
                **self.hydro.settings.describe(),
                "gauges": [{**g, "csv": p} for g, p in zip(self.gauges.gauges, self.gauges.paths,
                                                           strict=True)] if self.gauges else [],
            },
        }

    async def loop(self) -> None:
        while not self.stop_event.is_set():
            if self.cfg.parent_pid is not None and os.getppid() != self.cfg.parent_pid:
                log.warning("parent %d is gone: stopping", self.cfg.parent_pid)
                break
            now = self.clock.target()
            caught_up = self.run_due(now, time.monotonic() + CATCH_UP_SLICE_S)
            self.mavlink.protocol_timers()
            self.wakeups += 1
            if not caught_up:
                # Behind (a busy machine): serve the sockets and ptys between slices of
                # catching up, as a real autopilot keeps serving its ports.
                self.behind_passes += 1
                await asyncio.sleep(0)
                continue
            nxt = self.next_event()
            delay = self.clock.wall_of(nxt) - time.monotonic() if math.isfinite(nxt) else MAX_SLEEP_S
            delay = min(MAX_SLEEP_S, max(MIN_SLEEP_S, delay))
            # A plain sleep: wait_for() would build a task and a timer per wake-up,
            # which is most of the loop's cost at 1x. Stopping waits <= 200 ms.
            await asyncio.sleep(delay)

    async def close(self) -> None:
        if self.gauges is not None:
            self.gauges.close(self.clock.now())
        if self._server is not None:
            self._server.close()
        await self.transports.close()
        for dev in (self.depth_dev, self.sidescan_dev, *(d for _n, d, _t in self.twins)):
            dev.close()
        if self.truth_file is not None:
            self.truth_file.close()
        _unlink_quietly(self.control_path)
        shutil.rmtree(self.tmpdir, ignore_errors=True)


async def run(cfg: SimConfig, out: IO[str] | None = None) -> int:
    sim = Simulator(cfg)
    loop = asyncio.get_running_loop()
    on_signals(loop, (signal.SIGINT, signal.SIGTERM), lambda _name: sim.stop_event.set())
    try:
        info = await sim.start()
        stream = out or sys.stdout
        stream.write(json.dumps(info) + "\n")
        stream.flush()
        await sim.loop()
    finally:
        await sim.close()
    return 0


@functools.lru_cache(maxsize=4)
def _load_river(path: str, current_mps: float) -> River:
    # Rasterising a reach takes ~0.3-1.5 s; in-process tests build many simulators.
    return River.load(path, current_max_mps=current_mps)


def _unlink_quietly(path: str) -> None:
    # A few microseconds of blocking file-system work at start and stop only.
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


def _finite(v: float) -> float | None:
    return round(v, 3) if math.isfinite(v) else None


__all__ = ["SimConfig", "Simulator", "run", "parse_fault", "FAULTS"]
