"""Kinematic boat on moving water.

The hull has a speed through the water and a heading, both limited by an
acceleration and a turn rate; over the ground it moves with its own velocity plus
the river's surface current plus a small wind drift. No dynamics beyond that: the
simulator is for testing software against plausible motion, not for tuning.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

#: (x, y) -> (east, north) current in m/s.
CurrentFn = Callable[[float, float], tuple[float, float]]
#: (x, y) -> True when the point is water.
WetFn = Callable[[float, float], bool]

#: Fraction of the wind speed a small hull drifts with (windage of a survey boat).
WIND_DRIFT_FACTOR = 0.03


@dataclass(frozen=True)
class BoatLimits:
    max_speed_mps: float = 5.0
    accel_mps2: float = 1.0
    decel_mps2: float = 2.0
    turn_rate_dps: float = 45.0


@dataclass
class BoatState:
    """True state in the local frame: x east, y north (m); heading clockwise from north."""

    x: float
    y: float
    heading_rad: float = 0.0
    speed_mps: float = 0.0  # through the water, along the heading
    yaw_rate_rps: float = 0.0
    vx: float = 0.0  # over the ground, east
    vy: float = 0.0  # over the ground, north
    aground: bool = False


@dataclass
class Command:
    """What the autopilot asks of the hull this step."""

    speed_mps: float = 0.0
    heading_rad: float | None = None  # None: keep the current heading


@dataclass
class Boat:
    state: BoatState
    limits: BoatLimits = field(default_factory=BoatLimits)
    current: CurrentFn | None = None
    wet: WetFn | None = None
    wind_east_mps: float = 0.0
    wind_north_mps: float = 0.0
    moored: bool = False
    #: The current at the hull in the last step (the autopilot's estimate of it).
    last_current: tuple[float, float] = (0.0, 0.0)

    def current_estimate(self, x: float, y: float) -> tuple[float, float]:
        """What the navigation controller effectively corrects for: the current it is in."""
        return self.last_current

    def step(self, dt: float, cmd: Command) -> None:
        """Advance ``dt`` seconds of simulated time."""
        s = self.state
        lim = self.limits
        if self.moored:
            s.speed_mps = s.vx = s.vy = s.yaw_rate_rps = 0.0
            return
        target = max(-1.0, min(lim.max_speed_mps, cmd.speed_mps))
        dv = target - s.speed_mps
        rate = lim.accel_mps2 if abs(target) > abs(s.speed_mps) else lim.decel_mps2
        s.speed_mps += max(-rate * dt, min(rate * dt, dv))
        if cmd.heading_rad is not None and abs(s.speed_mps) > 0.05:
            err = _wrap(cmd.heading_rad - s.heading_rad)
            max_turn = math.radians(lim.turn_rate_dps) * dt
            turn = max(-max_turn, min(max_turn, err))
            s.heading_rad = _wrap(s.heading_rad + turn)
            s.yaw_rate_rps = turn / dt if dt > 0 else 0.0
        else:
            s.yaw_rate_rps = 0.0
        cx, cy = self.current(s.x, s.y) if self.current is not None else (0.0, 0.0)
        self.last_current = (cx, cy)
        vx = s.speed_mps * math.sin(s.heading_rad) + cx + WIND_DRIFT_FACTOR * self.wind_east_mps
        vy = s.speed_mps * math.cos(s.heading_rad) + cy + WIND_DRIFT_FACTOR * self.wind_north_mps
        nx, ny = s.x + vx * dt, s.y + vy * dt
        if self.wet is not None and not self.wet(nx, ny):
            # Touching the bank: the hull stops there (a boat does not climb ashore).
            s.aground = True
            s.vx = s.vy = 0.0
            s.speed_mps = min(s.speed_mps, 0.0) if cmd.speed_mps <= 0 else s.speed_mps
            # Let it steer away: allow motion that ends in water only.
            return
        s.aground = False
        s.x, s.y, s.vx, s.vy = nx, ny, vx, vy


def _wrap(a: float) -> float:
    """Angle to (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def bearing_rad(x0: float, y0: float, x1: float, y1: float) -> float:
    """Compass bearing (clockwise from north) from (x0, y0) to (x1, y1)."""
    return math.atan2(x1 - x0, y1 - y0)
