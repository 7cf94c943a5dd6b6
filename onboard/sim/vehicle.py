"""The simulated vehicle: an ArduPilot-Rover-like autopilot's behaviour (boat frame).

Modes, arming, failsafes, battery, the GPS and EKF estimate, home, mission storage
and execution, navigation. It knows nothing of links or messages: what it says
(STATUSTEXT, a waypoint reached) goes to its listeners, and the MAVLink endpoint
(:mod:`onboard.sim.endpoint`) reports its state and turns commands into calls of
its methods. The behaviour copies what ArduPilot Rover 4.7 does, as recorded in
``/work/shared/captures`` and described in ``docs/simulator.md``; where this file
and ArduPilot differ, this file is wrong.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from missions.plans.planfile import DEFAULT_CAPACITY
from onboard.sim.clock import SimClock
from onboard.sim.mission_run import MissionItem, MissionRunner
from onboard.sim.modes import (
    _MANUAL_INPUT_MODES,
    _NAV_MODES,
    AUTO,
    CIRCLE,
    DOCK,
    FOLLOW,
    GUIDED,
    HOLD,
    INITIALISING,
    LOITER,
    MODE_NAMES,
    RTL,
    SETTABLE_MODES,
    SIMPLE,
    SMART_RTL,
)
from onboard.sim.params import ParamTable
from onboard.sim.physics import Boat, Command

if TYPE_CHECKING:
    from onboard.sim.bathymetry import Hydro

log = logging.getLogger(__name__)

@dataclass
class Faults:
    link_down_until: float = -1.0  # simulated seconds
    gps_lost_until: float = -1.0
    battery_low: bool = False


Geo = Callable[[float, float], tuple[float, float]]

#: ArduPilot's limit depends on its storage; the simulator holds what a PixHawk with FRAM
#: holds, the planner's and the executor's default too (one default: issue 28).
MAX_MISSION_ITEMS = DEFAULT_CAPACITY


class Vehicle(MissionRunner):
    """The vehicle's brain: modes, arming, failsafes, battery, mission (:class:`MissionRunner`), navigation.

    It speaks through listeners: ``on_statustext(severity, text)``,
    ``on_item_reached(seq)`` and ``on_boot()`` (state reset at every boot, before the
    ``on_reboot`` callbacks of a reboot).
    """

    def __init__(
        self,
        clock: SimClock,
        boat: Boat,
        to_lonlat: Geo,
        to_xy: Geo,
        *,
        gps_noise_m: float = 0.3,
        seed: int = 0,
        speed_of: Callable[[float, float], tuple[float, float]] | None = None,
    ) -> None:
        self.clock = clock
        self.boat = boat
        self.to_lonlat = to_lonlat
        self.to_xy = to_xy
        self.current_at = speed_of
        self.params = ParamTable()
        self.on_statustext: list[Callable[[int, str], None]] = []
        self.on_item_reached: list[Callable[[int], None]] = []
        self.on_boot: list[Callable[[], None]] = []
        self.rng = random.Random(seed)
        self.gps_noise_m = gps_noise_m
        #: The hydrographic truths (water level, attitude, GNSS heights); None: none.
        self.hydro: Hydro | None = None
        # Its own generator: the position noise's sequence stays what it was without heights.
        self._height_rng = random.Random(seed + 4242)
        self._v_err = 0.0
        #: The latest GNSS solution's antenna ellipsoid height (m), when heights are simulated.
        self.gps_height: float | None = None
        self.faults = Faults()
        #: Mission storage capacity (items incl. home); ArduPilot's depends on the board.
        self.max_mission_items = MAX_MISSION_ITEMS
        self.on_reboot: list[Callable[[], None]] = []
        self._boot(first=True)
        # Missions survive a reboot (they are in storage): kept outside _boot.
        self.missions: dict[int, list[MissionItem]] = {0: [self.home_item()], 1: [], 2: []}

    # -- lifecycle ----------------------------------------------------------------------

    #: Simulated seconds after boot before mission storage is up (uploads refused until
    #: then, as on Rover SITL); ``--storage-delay`` sets it (tests that must see the
    #: refusal whatever the machine's load make it long).
    storage_delay_s = 3.0

    def set_storage_delay(self, seconds: float) -> None:
        self.storage_delay_s = seconds
        self.storage_t = self.alive_t + seconds

    def _boot(self, first: bool = False) -> None:
        t = self.clock.now()
        # A reboot is silent for a few seconds (bootloader, drivers); then MAVLink is
        # up while the vehicle reports INITIALISING for 2 s, as in the capture.
        self.alive_t = t if first else t + 3.0
        self.boot_t = self.alive_t
        self.ready_t = self.alive_t + 2.0
        self.fix_t = self.alive_t + 4.0  # first GPS fix
        # Calibrated on Rover SITL 4.7 (1x): uploads refused for the first moments
        # ("Only 0 items are supported"); a fix, then the pre-arm bit, then the EKF
        # using GPS (~40 s there; shortened here, same order) — until then arming
        # works but navigation modes are refused.
        self.storage_t = self.alive_t + self.storage_delay_s
        self.prearm_t = self.fix_t + 2.0
        self.ekf_t = self.fix_t + 6.0
        self.mode = INITIALISING
        self.armed = False
        self.home: tuple[float, float] | None = None  # lon, lat
        self.home_last_update = -1e9
        self.cur = 0
        self.mission_state = "stopped"  # stopped | running | complete
        self.nav_target: tuple[float, float] | None = None  # x, y
        self.nav_origin: tuple[float, float] | None = None
        self.loiter_point: tuple[float, float] | None = None
        self.hold_until: float | None = None
        self.speed_override: float | None = None
        self.jump_counts: dict[int, int] = {}
        self.reached_destination = False
        self.gps_bias = [0.0, 0.0]
        self.dr_error = [0.0, 0.0]
        self.gps_sample: tuple[float, float, float, float, float] | None = None  # t, x, y, vx, vy
        self.last_gps_t = -1.0
        self.ekf_failsafe = False
        self._gps_lost_since = t
        self.batt_failsafe = False
        self.consumed_mah = 0.0 if first else getattr(self, "consumed_mah", 0.0)
        self.throttle_pct = 0.0
        for cb in self.on_boot:
            cb()
        if not first:
            for cb in self.on_reboot:
                cb()

    def reboot(self) -> None:
        """Power-cycle the autopilot: disarmed, MANUAL after boot, mission at item 0."""
        log.info("autopilot reboot")
        self._boot()

    @property
    def booted(self) -> bool:
        """MAVLink is up (possibly still INITIALISING)."""
        return self.clock.now() >= self.alive_t

    @property
    def below_arm_voltage(self) -> bool:
        """BATT_ARM_VOLT above the pack's voltage (Rover SITL: "PreArm: Battery 1 below
        minimum arming voltage", arming FAILED, the pre-arm bit unhealthy)."""
        need = float(self.params.get("BATT_ARM_VOLT"))
        return need > 0 and self.voltage() < need

    @property
    def prearm_ok(self) -> bool:
        return self.clock.now() >= self.prearm_t and not self.ekf_failsafe and not self.below_arm_voltage

    @property
    def ekf_position_ok(self) -> bool:
        """The EKF has an absolute position (is using GPS) and has not failed."""
        return self.clock.now() >= self.ekf_t and not self.ekf_failsafe

    def time_boot_ms(self, t: float | None = None) -> int:
        return int(((self.clock.now() if t is None else t) - self.boot_t) * 1000)

    # -- speaking ----------------------------------------------------------------------

    def statustext(self, severity: int, text: str) -> None:
        for cb in self.on_statustext:
            cb(severity, text)

    # -- position -----------------------------------------------------------------------

    @property
    def has_fix(self) -> bool:
        t = self.clock.now()
        return t >= self.fix_t and t >= self.faults.gps_lost_until

    def ekf_xy(self) -> tuple[float, float]:
        """The autopilot's estimate of its position: truth + GPS bias (+ dead-reckoning drift)."""
        s = self.boat.state
        return (s.x + self.gps_bias[0] + self.dr_error[0], s.y + self.gps_bias[1] + self.dr_error[1])

    def gps_tick(self, t: float, dt: float) -> None:
        """A 5 Hz GPS solution; also evolves the slow bias and dead-reckoning error."""
        # First-order Gauss-Markov bias, time constant 60 s (typical of a non-RTK receiver).
        tau = 60.0
        a = math.exp(-dt / tau)
        sd = self.gps_noise_m * math.sqrt(max(0.0, 1 - a * a))
        self.gps_bias = [a * b + self.rng.gauss(0, sd) for b in self.gps_bias]
        s = self.boat.state
        if t < self.faults.gps_lost_until:
            # Dead reckoning: the estimate walks away at ~0.3 m/s.
            self.dr_error = [e + self.rng.gauss(0, 0.3 * math.sqrt(dt)) + 0.2 * dt for e in self.dr_error]
        else:
            self.dr_error = [e * math.exp(-dt / 2.0) for e in self.dr_error]
        if self.has_fix:
            white = 0.3 * self.gps_noise_m
            # GPS_RAW_INT reports the solution 120 ms behind the EKF's output.
            lag = 0.12
            self.gps_sample = (t - lag,
                               s.x - s.vx * lag + self.gps_bias[0] + self.rng.gauss(0, white),
                               s.y - s.vy * lag + self.gps_bias[1] + self.rng.gauss(0, white),
                               s.vx, s.vy)
            h = self.hydro
            if h is not None and h.settings.gnss_heights:
                # Vertical error: first-order Gauss-Markov (an RTK height wanders slowly).
                st = h.settings
                a = math.exp(-dt / st.gnss_v_tau_s)
                self._v_err = a * self._v_err + self._height_rng.gauss(
                    0.0, st.gnss_v_sigma_m * math.sqrt(max(0.0, 1 - a * a)))
                self.gps_height = h.antenna_ellipsoid_height(
                    t - lag, s.x - s.vx * lag, s.y - s.vy * lag) + self._v_err
        self.last_gps_t = t

    def home_item(self) -> MissionItem:
        lon, lat = self.home if self.home is not None else (0.0, 0.0)
        return MissionItem(0, mavlink.MAV_FRAME_GLOBAL, 16, 0, 1, 0, 0, 0, 0,
                           int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0)

    def set_home_here(self) -> None:
        x, y = self.ekf_xy()
        lon, lat = self.to_lonlat(x, y)
        self.set_home(lon, lat)

    def set_home(self, lon: float, lat: float) -> None:
        self.home = (lon, lat)
        self.home_last_update = self.clock.now()
        self.missions[0][0] = self.home_item()

    # -- modes --------------------------------------------------------------------------

    def set_mode(self, mode: int, reason: str = "gcs") -> bool:
        if mode not in SETTABLE_MODES:
            return False
        if mode == AUTO and len(self.missions[0]) <= 1:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        if mode in _NAV_MODES and (self.ekf_failsafe or self.clock.now() < self.ekf_t):
            # Navigation modes need a position estimate (none before the first fix,
            # none once the EKF failsafe has tripped).
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        if mode in (RTL, SMART_RTL) and self.home is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        prev = self.mode
        if prev == AUTO and mode != AUTO and self.mission_state == "running":
            self.mission_state = "stopped"
        self.mode = mode
        self.reached_destination = False
        self.nav_target = None
        self.loiter_point = None
        x, y = self.ekf_xy()
        if mode == LOITER:
            self.loiter_point = (x, y)
        elif mode in (RTL, SMART_RTL) and self.home is not None:
            self.nav_origin = (x, y)
            self.nav_target = self.to_xy(*self.home)
        elif mode == GUIDED:
            self.loiter_point = (x, y)
        elif mode == AUTO:
            self.start_or_resume()
        log.info("mode %s -> %s (%s)", MODE_NAMES.get(prev), MODE_NAMES.get(mode), reason)
        return True

    def arm(self, force: bool) -> tuple[bool, str]:
        if self.armed:
            return True, ""
        if not force:
            if not self.has_fix or self.ekf_failsafe or self.clock.now() < self.prearm_t:
                return False, "PreArm: Need Position Estimate"
            if self.batt_failsafe:
                return False, "PreArm: Battery 1 low voltage failsafe"
            if self.below_arm_voltage:
                return False, "Arm: Battery 1 below minimum arming voltage"
        self.armed = True
        self.set_home_here()  # ArduPilot sets home where it is armed
        self.boat.moored = False
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Throttle armed")
        return True, ""

    def disarm(self) -> None:
        if not self.armed:
            return
        self.armed = False
        # Rover resets the mission to its first item on disarm, except in AUTO, where it is
        # kept (AP_Arming_Rover::disarm; measured on Rover SITL 4.7: disarmed in AUTO after
        # "Mission Complete", MISSION_CURRENT stays at the last item).
        if self.mode != AUTO:
            self.cur = 0
            self.jump_counts.clear()
        self.hold_until = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Throttle disarmed")

    # -- control loop -------------------------------------------------------------------

    def update(self, t: float, dt: float) -> Command:
        """Run the autopilot for one step; returns what to ask of the hull."""
        if self.mode == INITIALISING and t >= self.ready_t:
            self.mode = int(self.params.get("INITIAL_MODE"))
        self._update_failsafes(t)
        if self.has_fix and not self.armed and t - self.home_last_update >= 5.0:
            # ArduPilot keeps moving home to the vehicle while disarmed.
            self.set_home_here()
        self._update_battery(dt)
        if not self.armed:
            self.throttle_pct = 0.0
            return Command(0.0, None)
        cmd = self._nav(t)
        self.throttle_pct = 100.0 * min(1.0, abs(cmd.speed_mps) / self.boat.limits.max_speed_mps)
        return cmd

    def _cruise_speed(self) -> float:
        if self.speed_override is not None:
            return self.speed_override
        if self.mode in (RTL, SMART_RTL) and self.params.get("RTL_SPEED") > 0:
            return self.params.get("RTL_SPEED")
        return self.params.get("WP_SPEED")

    def _nav(self, t: float) -> Command:
        mode = self.mode
        if mode in _MANUAL_INPUT_MODES or mode in (HOLD, FOLLOW, SIMPLE, DOCK, CIRCLE, INITIALISING):
            return Command(0.0, None)  # no RC input: motor stopped, the boat drifts
        x, y = self.ekf_xy()
        if mode == LOITER or (mode == GUIDED and self.nav_target is None) or \
                (mode == AUTO and self.mission_state != "running") or \
                (mode in (RTL, SMART_RTL, GUIDED) and self.reached_destination):
            return self._hold_station(x, y, self.loiter_point or (x, y))
        if mode == AUTO:
            it = self.missions[0][self.cur] if self.cur < len(self.missions[0]) else None
            if it is None or self.nav_target is None:
                return self._hold_station(x, y, self.loiter_point or (x, y))
            if it.command == 17:  # LOITER_UNLIM
                return self._hold_station(x, y, self.nav_target)
            if self.hold_until is not None:
                if t >= self.hold_until:
                    self.hold_until = None
                    self._reached(it)
                    return Command(0.0, None)
                return self._hold_station(x, y, self.nav_target)
            if self._arrived(x, y):
                delay = it.p1 if it.command in (16, 19) else 0.0
                if delay > 0:
                    self.hold_until = t + delay
                    return self._hold_station(x, y, self.nav_target)
                if it.command == 20:
                    self._reached(it)
                    return Command(0.0, None)
                self._reached(it)
                if self.mission_state != "running":
                    return self._hold_station(x, y, self.loiter_point or (x, y))
                return self._follow(x, y)
            return self._follow(x, y)
        # RTL / GUIDED on their way.
        if self.nav_target is None:
            return self._hold_station(x, y, (x, y))
        if self._arrived(x, y):
            self.reached_destination = True
            self.loiter_point = self.nav_target
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Reached destination")
            return self._hold_station(x, y, self.nav_target)
        return self._follow(x, y)

    def _arrived(self, x: float, y: float) -> bool:
        assert self.nav_target is not None
        tx, ty = self.nav_target
        radius = self.params.get("WP_RADIUS")
        if math.hypot(tx - x, ty - y) <= radius:
            return True
        # Rover also counts a waypoint as reached once the boat has passed it.
        if self.nav_origin is not None:
            ox, oy = self.nav_origin
            sx, sy = tx - ox, ty - oy
            seg = math.hypot(sx, sy)
            if seg > 1e-6:
                along = ((x - ox) * sx + (y - oy) * sy) / seg
                return along >= seg
        return False

    def _current_estimate(self, x: float, y: float) -> tuple[float, float]:
        # The navigation controller corrects for the current through its cross-track
        # and speed loops; using the local current here gives the same steady state.
        return self.current_at(x, y) if self.current_at is not None else (0.0, 0.0)

    def _follow(self, x: float, y: float) -> Command:
        """Track the line from nav_origin to nav_target at cruise speed (pure pursuit)."""
        assert self.nav_target is not None
        tx, ty = self.nav_target
        ox, oy = self.nav_origin if self.nav_origin is not None else (x, y)
        sx, sy = tx - ox, ty - oy
        seg = math.hypot(sx, sy)
        lookahead = max(3.0 * self.params.get("WP_RADIUS"), 5.0)
        if seg > 1e-6:
            ux, uy = sx / seg, sy / seg
            along = (x - ox) * ux + (y - oy) * uy
            a = min(seg, along + lookahead)
            px, py = ox + a * ux, oy + a * uy
        else:
            px, py = tx, ty
        speed = self._cruise_speed()
        return self._ground_velocity(x, y, px, py, speed)

    def _hold_station(self, x: float, y: float, point: tuple[float, float]) -> Command:
        px, py = point
        d = math.hypot(px - x, py - y)
        speed = min(self._cruise_speed(), 0.5 * d)
        if d < 0.3:
            speed = 0.0
        return self._ground_velocity(x, y, px, py, speed, hold=True)

    def _ground_velocity(self, x: float, y: float, px: float, py: float, speed: float,
                         hold: bool = False) -> Command:
        d = math.hypot(px - x, py - y)
        if d < 1e-6:
            dx = dy = 0.0
        else:
            dx, dy = (px - x) / d * speed, (py - y) / d * speed
        cx, cy = self._current_estimate(x, y)
        wx, wy = dx - cx, dy - cy
        w = math.hypot(wx, wy)
        if w < 0.05:
            return Command(0.0, None)
        heading = math.atan2(wx, wy)
        err = abs((heading - self.boat.state.heading_rad + math.pi) % (2 * math.pi) - math.pi)
        # Slow down while turning hard, as Rover's speed controller does in corners.
        factor = max(0.2, math.cos(min(err, math.pi / 2)))
        return Command(min(w, self.boat.limits.max_speed_mps) * factor if not hold else
                       min(w, self.boat.limits.max_speed_mps), heading)

    def _update_failsafes(self, t: float) -> None:
        if not self.armed and self.below_arm_voltage and t >= getattr(self, "_prearm_said_t", -1e9) + 30.0:
            # ArduPilot reports a failing pre-arm check while disarmed, every 30 s.
            self._prearm_said_t = t
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Battery 1 below minimum arming voltage")
        lost = t < self.faults.gps_lost_until
        if lost and not self.ekf_failsafe:
            # The EKF dead-reckons for a while; its failsafe trips after ~5 s.
            if t >= self._gps_lost_since + 5.0:
                self.ekf_failsafe = True
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "EKF failsafe")
                if self.armed and self.mode in _NAV_MODES and int(self.params.get("FS_EKF_ACTION")) == 1:
                    self.set_mode(HOLD, "ekf failsafe")
        if not lost:
            self._gps_lost_since = t
            if self.ekf_failsafe:
                self.ekf_failsafe = False
                self.statustext(mavlink.MAV_SEVERITY_CRITICAL, "EKF failsafe cleared")

    def _update_battery(self, dt: float) -> None:
        current_a = 0.8 + 12.0 * (self.throttle_pct / 100.0) ** 2
        self.consumed_mah += current_a * dt / 3.6
        self.current_a = current_a
        if self.faults.battery_low and not self.batt_failsafe:
            self.batt_failsafe = True
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                            f"Battery 1 is low {self.voltage():.2f}V used {self.consumed_mah:.0f} mAh")
            act = int(self.params.get("BATT_FS_LOW_ACT"))
            if self.armed and act in (1, 3, 4):
                self.set_mode(RTL, "battery failsafe")
            elif self.armed and act == 2:
                self.set_mode(HOLD, "battery failsafe")

    def voltage(self) -> float:
        if self.faults.battery_low:
            return 10.4
        cap = max(1.0, self.params.get("BATT_CAPACITY"))
        frac = max(0.0, 1.0 - self.consumed_mah / cap)
        return 11.1 + 1.5 * frac - 0.02 * getattr(self, "current_a", 0.8)

    def battery_remaining(self) -> int:
        if self.faults.battery_low:
            return 9
        cap = max(1.0, self.params.get("BATT_CAPACITY"))
        return max(0, min(100, int(round(100 * (1.0 - self.consumed_mah / cap)))))

    # -- commands (from the endpoint) ---------------------------------------------------

    def guided_to(self, lon: float, lat: float) -> None:
        x, y = self.ekf_xy()
        self.nav_origin = (x, y)
        self.nav_target = self.to_xy(lon, lat)
        self.reached_destination = False

    def set_current(self, seq: int) -> None:
        if self.mode == AUTO and self.mission_state == "running":
            self.start_item(max(1, seq))
        else:
            self.cur = seq
            if self.mission_state == "complete":
                self.mission_state = "stopped"

    # -- state for the control interface ------------------------------------------------

    def snapshot(self, link_up: bool, links: int) -> dict[str, Any]:
        """The vehicle's state for the simulator's control socket (``link_up`` and
        ``links``: the endpoint's, kept in their place in the listing)."""
        s = self.boat.state
        lon, lat = self.to_lonlat(s.x, s.y)
        return {
            "t_sim_s": round(self.clock.now(), 3),
            "mode": MODE_NAMES.get(self.mode, str(self.mode)),
            "custom_mode": self.mode,
            "armed": self.armed,
            "mission_seq": self.cur,
            "mission_count": len(self.missions[0]),
            "mission_state": self.mission_state,
            "true_lon": lon,
            "true_lat": lat,
            "x_m": round(s.x, 3),
            "y_m": round(s.y, 3),
            "heading_deg": round(math.degrees(s.heading_rad) % 360.0, 2),
            "speed_water_mps": round(s.speed_mps, 3),
            "ground_speed_mps": round(math.hypot(s.vx, s.vy), 3),
            "home": list(self.home) if self.home else None,
            "gps_fix": self.has_fix,
            "ekf_failsafe": self.ekf_failsafe,
            "battery_failsafe": self.batt_failsafe,
            "link_up": link_up,
            "booted": self.booted,
            "aground": s.aground,
            "links": links,
        }
