"""Survey-like test missions: a zig-zag down the middle of a river, or in open water.

For tests, benchmarks and rehearsals of the simulator; the real planners live in
``missions/``. Items are ``(lat, lon)`` pairs; callers add home at seq 0.
"""

from __future__ import annotations

import math

import numpy as np

from missions.geo import LocalProjection
from onboard.sim.river import River


def river_zigzag(river: River, n: int, *, leg_m: float = 20.0, spacing_m: float = 5.0,
                 start_along_m: float | None = None) -> list[tuple[float, float]]:
    """``n`` waypoints crossing the channel's middle, advancing ``spacing_m`` downstream each."""
    f = river.field
    ii, jj = np.nonzero(f.wet & (f.dist_bank_m > 0.7 * f.half_width_m))
    along = f.along_m[ii, jj]
    xs = f.x0 + jj * f.cell_m
    ys = f.y0 + ii * f.cell_m
    if start_along_m is None:
        hx, hy = river.nearest_water_start()
        k = int(np.argmin((xs - hx) ** 2 + (ys - hy) ** 2))
        start_along_m = float(along[k])
    order = np.argsort(along)
    along_s, xs_s, ys_s = along[order], xs[order], ys[order]
    out: list[tuple[float, float]] = []
    window = max(f.cell_m, 5.0)
    for k in range(n):
        s = start_along_m + k * spacing_m
        lo, hi = np.searchsorted(along_s, [s - window, s + window])
        if hi <= lo:
            raise ValueError(f"river_zigzag: the river ends before {n} waypoints (at item {k})")
        cx, cy = float(xs_s[lo:hi].mean()), float(ys_s[lo:hi].mean())
        fx = f.sample_scalar(f.flow_x, cx, cy)
        fy = f.sample_scalar(f.flow_y, cx, cy)
        norm = math.hypot(fx, fy) or 1.0
        side = 0.5 * leg_m * (1 if k % 2 else -1)
        px, py = cx + side * fy / norm, cy - side * fx / norm
        lon, lat = river.proj.to_wgs84(px, py)
        out.append((float(lat), float(lon)))
    return out


def open_water_zigzag(lat0: float, lon0: float, n: int, *, leg_m: float = 20.0, spacing_m: float = 5.0,
                      bearing_deg: float = 0.0) -> list[tuple[float, float]]:
    """The same pattern around a start point, advancing along ``bearing_deg`` (for a SITL)."""
    proj = LocalProjection(lon0, lat0)
    b = math.radians(bearing_deg)
    ux, uy = math.sin(b), math.cos(b)
    out = []
    for k in range(n):
        a = (k + 1) * spacing_m
        side = 0.5 * leg_m * (1 if k % 2 else -1)
        x, y = a * ux + side * uy, a * uy - side * ux
        lon, lat = proj.to_wgs84(x, y)
        out.append((float(lat), float(lon)))
    return out
