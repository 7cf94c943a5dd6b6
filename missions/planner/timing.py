"""Predicted survey time of a path under a current (docs/planner.md, "Time").

The autopilot (ArduPilot Rover, and our simulator) holds the line between waypoints and
drives the boat at WP_SPEED *over the ground*, as far as the throttle allows. The boat
makes at most ``boat_speed_mps`` through the water. On a leg of ground direction u in a
current c it crabs into the current to hold the line; the fastest it can then go along
the line is

    g = c·u + sqrt(V² − (c × u)²)

(its water velocity g·u − c has magnitude V), and it goes min(WP_SPEED, g). Legs are cut
into pieces of at most PIECE_M, each timed with the current at its middle. At each
waypoint the boat turns at ``turn_rate_dps`` and slows while its heading is off the new
leg by e, to cos e of its speed (at least a fifth: Rover's speed controller slows in
corners; our simulator does the same), decelerating and accelerating within its limits:
the time that costs over going straight on is a per-angle table (:func:`turn_penalty_s`).
Plus the start (accelerating from rest) and the stop at the end.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from missions.planner.current import Current
from missions.river.geo import FloatArray

#: Legs are timed in pieces of at most this length (m), each with the current at its middle.
PIECE_M = 20.0
#: Slowest fraction of its speed the boat keeps in a hard turn (the simulator's, Rover-like).
TURN_MIN_FACTOR = 0.2


@dataclass(frozen=True)
class BoatModel:
    boat_speed_mps: float = 2.0  # through the water, at the throttle it surveys with
    wp_speed_mps: float | None = None  # the autopilot's WP_SPEED over the ground; None: not limiting
    accel_mps2: float = 1.0  # ATC_ACCEL_MAX
    decel_mps2: float = 2.0  # ATC_DECEL_MAX
    turn_rate_dps: float = 45.0


@dataclass(frozen=True)
class TimeEstimate:
    total_s: float
    moving_s: float  # legs at their ground speed
    turns_s: float  # what the turns add
    ends_s: float  # starting from rest and stopping
    leg_s: FloatArray  # per leg (moving time only)


def ground_speeds(pts: FloatArray, current: Current, boat: BoatModel) -> tuple[FloatArray, FloatArray]:
    """(time per leg in s, ground speed per piece) over the path's legs."""
    d = np.diff(pts, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    n = np.maximum(1, np.ceil(seg / PIECE_M).astype(int))
    leg_of = np.repeat(np.arange(len(seg)), n)
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])
    k = np.arange(len(leg_of)) - starts[leg_of]
    frac = (k + 0.5) / n[leg_of]
    mids = pts[:-1][leg_of] + d[leg_of] * frac[:, None]
    u = d[leg_of] / np.maximum(seg[leg_of], 1e-12)[:, None]
    c = current.at(mids) if len(mids) else np.zeros((0, 2))
    along = (c * u).sum(axis=1)
    across = c[:, 0] * u[:, 1] - c[:, 1] * u[:, 0]
    v = boat.boat_speed_mps
    g = along + np.sqrt(np.maximum(v * v - across**2, 0.0))
    if boat.wp_speed_mps is not None:
        g = np.minimum(g, boat.wp_speed_mps)
    g = np.maximum(g, 1e-3)  # the caller refuses currents the boat cannot stem
    piece = seg[leg_of] / n[leg_of]
    leg_s: FloatArray = np.bincount(leg_of, weights=piece / g, minlength=len(seg)).astype(float)
    gs: FloatArray = np.asarray(g, float)
    return leg_s, gs


@functools.lru_cache(maxsize=64)
def _penalty_table(speed: float, accel: float, decel: float, rate_dps: float) -> tuple[float, ...]:
    """Lost seconds for a turn of 0…180° (1° steps) at ``speed``: a 1-D run of the turn."""
    dt = 0.02
    out = []
    for deg in range(181):
        err = math.radians(deg)
        s = speed
        lost = 0.0
        t = 0.0
        while (err > 1e-9 or s < speed - 1e-6) and t < 120.0:
            want = speed * max(TURN_MIN_FACTOR, math.cos(min(err, math.pi / 2)))
            if s > want:
                s = max(want, s - decel * dt)
            else:
                s = min(want, s + accel * dt)
            err = max(0.0, err - math.radians(rate_dps) * dt)
            lost += (1.0 - s / speed) * dt
            t += dt
        out.append(lost)
    return tuple(out)


def turn_penalty_s(turn_deg: FloatArray, speed: float, boat: BoatModel) -> FloatArray:
    table = np.asarray(_penalty_table(round(speed, 2), boat.accel_mps2, boat.decel_mps2, boat.turn_rate_dps))
    out: FloatArray = np.interp(np.clip(turn_deg, 0.0, 180.0), np.arange(181.0), table)
    return out


def predict(pts: FloatArray, current: Current, boat: BoatModel) -> TimeEstimate:
    """Predicted time from the first waypoint to the last, under ``current``."""
    pts = np.asarray(pts, float)
    d = np.diff(pts, axis=0)
    keep = np.hypot(d[:, 0], d[:, 1]) > 1e-6
    pts = np.vstack([pts[:1], pts[1:][keep]]) if len(pts) else pts
    if len(pts) < 2:
        return TimeEstimate(0.0, 0.0, 0.0, 0.0, np.zeros(0))
    leg_s, _ = ground_speeds(pts, current, boat)
    d = np.diff(pts, axis=0)
    head = np.arctan2(d[:, 1], d[:, 0])
    turn = np.degrees(np.abs((np.diff(head) + np.pi) % (2 * np.pi) - np.pi))
    # The turn is flown at the hull's speed through the water, which the throttle sets.
    speed = boat.boat_speed_mps if boat.wp_speed_mps is None else min(boat.boat_speed_mps, boat.wp_speed_mps)
    turns = float(turn_penalty_s(turn, speed, boat).sum())
    ends = speed / (2 * boat.accel_mps2) + speed / (2 * boat.decel_mps2)
    moving = float(leg_s.sum())
    return TimeEstimate(moving + turns + ends, moving, turns, ends, leg_s)
