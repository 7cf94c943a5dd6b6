"""Survey-like test missions: boustrophedon lines along a river, or in open water.

For tests, benchmarks and rehearsals of the simulator; the real planners live in
``missions/``. A mission of ``n`` waypoints is cut into lines of ``per_line``
waypoints ``spacing_m`` apart, running along the river (alternately downstream and
upstream) and ``line_gap_m`` apart across it, centred on the channel's middle.
Items are ``(lat, lon)`` pairs; callers add home at seq 0.
"""

from __future__ import annotations

import math

import numpy as np

from missions.river.geo import LocalProjection
from onboard.sim.river import River


def _offsets(n: int, per_line: int, spacing_m: float, line_gap_m: float) -> list[tuple[float, float]]:
    """(along, across) of each waypoint in a boustrophedon pattern."""
    lines = math.ceil(n / per_line)
    out = []
    for k in range(n):
        line, i = divmod(k, per_line)
        along = (i if line % 2 == 0 else per_line - 1 - i) * spacing_m
        across = (line - (lines - 1) / 2.0) * line_gap_m
        out.append((along, across))
    return out


def river_survey(river: River, n: int, *, per_line: int = 25, spacing_m: float = 10.0,
                 line_gap_m: float = 10.0, start_along_m: float | None = None) -> list[tuple[float, float]]:
    """``n`` waypoints on lines that follow the channel's middle from the launch point down."""
    f = river.field
    ii, jj = np.nonzero(f.wet & (f.dist_bank_m > 0.7 * f.half_width_m))
    along = f.along_m[ii, jj]
    xs = f.x0 + jj * f.cell_m
    ys = f.y0 + ii * f.cell_m
    if start_along_m is None:
        hx, hy = river.nearest_water_start()
        k = int(np.argmin((xs - hx) ** 2 + (ys - hy) ** 2))
        start_along_m = float(along[k]) + 20.0
    order = np.argsort(along)
    along_s, xs_s, ys_s = along[order], xs[order], ys[order]
    window = max(f.cell_m, 5.0)
    out: list[tuple[float, float]] = []
    for k, (a, c) in enumerate(_offsets(n, per_line, spacing_m, line_gap_m)):
        s = start_along_m + a
        lo, hi = np.searchsorted(along_s, [s - window, s + window])
        if hi <= lo:
            raise ValueError(f"river_survey: the river ends before item {k}")
        cx, cy = float(xs_s[lo:hi].mean()), float(ys_s[lo:hi].mean())
        fx = f.sample_scalar(f.flow_x, cx, cy)
        fy = f.sample_scalar(f.flow_y, cx, cy)
        norm = math.hypot(fx, fy) or 1.0
        px, py = cx + c * fy / norm, cy - c * fx / norm
        lon, lat = river.proj.to_wgs84(px, py)
        out.append((float(lat), float(lon)))
    return out


def open_water_survey(lat0: float, lon0: float, n: int, *, per_line: int = 25, spacing_m: float = 10.0,
                      line_gap_m: float = 10.0, bearing_deg: float = 0.0) -> list[tuple[float, float]]:
    """The same pattern starting 20 m from a point, lines along ``bearing_deg`` (for a SITL)."""
    proj = LocalProjection(lon0, lat0)
    b = math.radians(bearing_deg)
    ux, uy = math.sin(b), math.cos(b)
    out = []
    for a, c in _offsets(n, per_line, spacing_m, line_gap_m):
        a += 20.0
        x, y = a * ux + c * uy, a * uy - c * ux
        lon, lat = proj.to_wgs84(x, y)
        out.append((float(lat), float(lon)))
    return out
