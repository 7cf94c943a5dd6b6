"""The river the simulated boat floats on: water polygon, channel fields, current.

Maps are read by ``missions.river.maps.load_map`` (through :func:`load_water_polygon`,
the one place that touches it); everything else works on the map's local metric
frame (``missions.river.geo.LocalProjection``).

:class:`ChannelField` rasterises the water once at start-up into a coarse grid
(about 40 000 water cells whatever the reach) holding, per cell, the distance to
the nearest bank, how central the cell is (0 at a bank, 1 mid-channel), the
distance along the river from the upstream end and the downstream unit vector.
Lookups are bilinear and vectorised, so the physics and the bathymetry cost a few
microseconds per query on a Pi.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import MultiPolygon, Polygon

from missions.river.geo import LocalProjection

FloatArray = npt.NDArray[np.float64]

#: Target number of water cells of the channel grid (resolution adapts to the reach).
TARGET_WATER_CELLS = 40_000
#: Cap on all cells of the grid (a meandering reach has a big, mostly dry bounding
#: box): 1.5 M cells keep each field at 12 MB, comfortable on a Pi.
MAX_GRID_CELLS = 1_500_000


@dataclass(frozen=True)
class RiverMap:
    """A water polygon in WGS84 plus its two cut ends (upstream first) and its frame."""

    name: str
    water_wgs84: Polygon | MultiPolygon
    water_local: Polygon | MultiPolygon
    projection: LocalProjection
    start_lonlat: tuple[float, float]
    end_lonlat: tuple[float, float] | None
    source: str


def load_water_polygon(path: str | Path) -> RiverMap:
    """Read a river map with ``missions.river.maps.load_map`` (GeoJSON polygon or grid).

    The one place the simulator reads maps: the planner, the simulator and the
    post-survey tool then agree on the water and on the local frame.
    """
    from missions.river.maps import load_map

    m = load_map(path)
    return RiverMap(
        name=Path(path).stem,
        water_wgs84=m.water_wgs84,
        water_local=m.water_local,
        projection=m.projection,
        start_lonlat=(float(m.start_lonlat[0]), float(m.start_lonlat[1])),
        end_lonlat=(float(m.end_lonlat[0]), float(m.end_lonlat[1])),
        source=m.provenance.source,
    )


class ChannelField:
    """Per-cell channel geometry on a coarse grid over the water, in local metres."""

    def __init__(
        self,
        water_local: Polygon | MultiPolygon,
        start_xy: tuple[float, float],
        end_xy: tuple[float, float] | None = None,
    ) -> None:
        self.water = water_local
        shapely.prepare(self.water)
        self.boundary = water_local.boundary
        shapely.prepare(self.boundary)
        area = float(water_local.area)
        minx, miny, maxx, maxy = water_local.bounds
        bbox_area = (maxx - minx) * (maxy - miny)
        self.cell_m = max(2.0, math.sqrt(area / TARGET_WATER_CELLS),
                          math.sqrt(bbox_area / MAX_GRID_CELLS))
        c = self.cell_m
        self.x0 = minx - 2 * c
        self.y0 = miny - 2 * c
        self.nx = int(math.ceil((maxx - self.x0) / c)) + 3
        self.ny = int(math.ceil((maxy - self.y0) / c)) + 3
        gx = self.x0 + c * np.arange(self.nx)
        gy = self.y0 + c * np.arange(self.ny)
        X, Y = np.meshgrid(gx, gy)  # shape (ny, nx)
        wet = shapely.contains_xy(self.water, X, Y)
        self.wet = wet
        dist = np.zeros(wet.shape)
        pts = shapely.points(X[wet], Y[wet])
        dist[wet] = shapely.distance(self.boundary, pts)
        self.dist_bank_m = dist
        self.half_width_m = self._half_width(dist, wet)
        self.along_m = self._geodesic(wet, start_xy)
        # Downstream = away from the upstream end and towards the downstream end:
        # either gradient alone points radially near its own seed.
        gx, gy = self._gradient(self.along_m, wet)
        if end_xy is not None:
            ex, ey = self._gradient(self._geodesic(wet, end_xy), wet)
            gx, gy = gx - ex, gy - ey
        self.flow_x, self.flow_y = self._normalise(gx, gy, wet)
        # Lookups interpolate without NaN checks: land cells hold 0 / the last value.
        self.along_m = np.where(np.isfinite(self.along_m), self.along_m, 0.0)

    # -- construction -----------------------------------------------------------------

    def _half_width(self, dist: FloatArray, wet: npt.NDArray[np.bool_]) -> FloatArray:
        """The local maximum of the bank distance: half the channel's width there."""
        if not wet.any():
            return dist
        half_width = float(np.percentile(dist[wet], 98))
        r = max(1, int(round(1.5 * half_width / self.cell_m)))
        local_max = _max_filter(_max_filter(dist, r, axis=0), r, axis=1)
        # At least one cell, so a channel narrower than the grid still has a middle.
        return np.maximum(local_max, 0.5 * self.cell_m)

    def _geodesic(self, wet: npt.NDArray[np.bool_], start_xy: tuple[float, float]) -> FloatArray:
        """Distance through the water from the upstream end (8-connected grid BFS)."""
        along = np.full(wet.shape, np.nan)
        wi, wj = np.nonzero(wet)
        if wi.size == 0:
            return along
        si = (start_xy[1] - self.y0) / self.cell_m
        sj = (start_xy[0] - self.x0) / self.cell_m
        d2 = (wi - si) ** 2 + (wj - sj) ** 2
        reach = 1.5 * float(np.percentile(self.dist_bank_m[wet], 98)) / self.cell_m
        seeds = np.array([int(np.argmin(d2))])
        del reach
        # Dijkstra on unit/diagonal steps would be exact; a two-weight BFS (chamfer
        # 1 / sqrt 2, relaxed in FIFO order) is within a few per cent and 5x faster.
        ny, nx = wet.shape
        flat_wet = wet.ravel()
        dist = np.full(ny * nx, np.inf)
        starts = (wi[seeds] * nx + wj[seeds]).tolist()
        dist[starts] = 0.0
        q: deque[int] = deque(starts)
        steps = ((-nx, 1.0), (nx, 1.0), (-1, 1.0), (1, 1.0),
                 (-nx - 1, 1.4142), (-nx + 1, 1.4142), (nx - 1, 1.4142), (nx + 1, 1.4142))
        dl = dist.tolist()
        wl = flat_wet.tolist()
        n = ny * nx
        while q:
            u = q.popleft()
            du = dl[u]
            for off, w in steps:
                v = u + off
                if 0 <= v < n and wl[v]:
                    dv = du + w
                    if dv < dl[v] - 1e-9:
                        dl[v] = dv
                        q.append(v)
        dist = np.asarray(dl).reshape(ny, nx) * self.cell_m
        along[wet] = dist[wet]
        along[~np.isfinite(along)] = np.nan
        return along

    @staticmethod
    def _gradient(along: FloatArray, wet: npt.NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
        """Gradient of a distance field using only wet neighbours, normalised."""
        a = np.pad(along, 1, constant_values=np.nan)
        c = a[1:-1, 1:-1]
        gx = _nanmean2(c - a[1:-1, :-2], a[1:-1, 2:] - c)
        gy = _nanmean2(c - a[:-2, 1:-1], a[2:, 1:-1] - c)
        norm = np.hypot(gx, gy)
        ok = wet & (norm > 1e-9)
        return (np.where(ok, gx / np.where(ok, norm, 1.0), 0.0),
                np.where(ok, gy / np.where(ok, norm, 1.0), 0.0))

    @staticmethod
    def _normalise(gx: FloatArray, gy: FloatArray, wet: npt.NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
        norm = np.hypot(gx, gy)
        ok = wet & (norm > 1e-9)
        fx = np.where(ok, gx / np.where(ok, norm, 1.0), 0.0)
        fy = np.where(ok, gy / np.where(ok, norm, 1.0), 0.0)
        # Smooth once (3x3 box) so the current does not jitter from cell to cell.
        fx, fy = _box3(fx), _box3(fy)
        norm = np.hypot(fx, fy)
        ok = wet & (norm > 1e-9)
        return (np.where(ok, fx / np.where(ok, norm, 1.0), 0.0),
                np.where(ok, fy / np.where(ok, norm, 1.0), 0.0))

    # -- lookups ----------------------------------------------------------------------

    def sample(self, grid: FloatArray, x: Any, y: Any,
               only: npt.NDArray[np.bool_] | None = None) -> FloatArray:
        """Bilinear interpolation of a per-cell field at local (x, y); NaN off the grid.

        With ``only`` (a per-cell mask, e.g. ``wet``) the weights are those of the masked
        cells alone, renormalised: a field undefined on dry cells stays smooth up to the
        bank (NaN where no neighbour is masked)."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        fj = (x - self.x0) / self.cell_m
        fi = (y - self.y0) / self.cell_m
        j0 = np.clip(np.floor(fj).astype(np.int64), 0, self.nx - 2)
        i0 = np.clip(np.floor(fi).astype(np.int64), 0, self.ny - 2)
        tx = np.clip(fj - j0, 0.0, 1.0)
        ty = np.clip(fi - i0, 0.0, 1.0)
        g = grid
        inside = (fj >= 0) & (fj <= self.nx - 1) & (fi >= 0) & (fi <= self.ny - 1)
        if only is None:
            v = (g[i0, j0] * (1 - tx) * (1 - ty) + g[i0, j0 + 1] * tx * (1 - ty)
                 + g[i0 + 1, j0] * (1 - tx) * ty + g[i0 + 1, j0 + 1] * tx * ty)
            return np.where(inside, v, np.nan)
        num = np.zeros(np.shape(fj))
        den = np.zeros(np.shape(fj))
        for di, dj, w in ((0, 0, (1 - tx) * (1 - ty)), (0, 1, tx * (1 - ty)),
                          (1, 0, (1 - tx) * ty), (1, 1, tx * ty)):
            wm = np.where(only[i0 + di, j0 + dj], w + 1e-9, 0.0)
            num += wm * g[i0 + di, j0 + dj]
            den += wm
        return np.where(inside & (den > 0), num / np.where(den > 0, den, 1.0), np.nan)

    def sample_scalar(self, grid: FloatArray, x: float, y: float) -> float:
        """:meth:`sample` for one point, ~50x faster than the array path."""
        fj = (x - self.x0) / self.cell_m
        fi = (y - self.y0) / self.cell_m
        if not (0.0 <= fj <= self.nx - 1 and 0.0 <= fi <= self.ny - 1):
            return math.nan
        j0 = min(int(fj), self.nx - 2)
        i0 = min(int(fi), self.ny - 2)
        tx = fj - j0
        ty = fi - i0
        return float(grid[i0, j0] * (1 - tx) * (1 - ty) + grid[i0, j0 + 1] * tx * (1 - ty)
                     + grid[i0 + 1, j0] * (1 - tx) * ty + grid[i0 + 1, j0 + 1] * tx * ty)

    def is_wet(self, x: Any, y: Any) -> npt.NDArray[np.bool_]:
        """Exact point-in-water test (vectorised)."""
        return np.asarray(shapely.contains_xy(self.water, np.asarray(x, float), np.asarray(y, float)))

    def bank_distance(self, x: Any, y: Any) -> FloatArray:
        """Exact distance to the nearest bank or island shore, metres (vectorised)."""
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(shapely.distance(self.boundary, shapely.points(xa, ya)), float)

    def centrality(self, x: Any, y: Any) -> FloatArray:
        """0 at a bank, 1 mid-channel; NaN outside the water (vectorised)."""
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        cen = np.clip(self.bank_distance(xa, ya) / self.sample(self.half_width_m, xa, ya), 0.0, 1.0)
        return np.where(self.is_wet(xa, ya), cen, np.nan)


@dataclass
class River:
    """A loaded river: map, projection, channel field and the current model."""

    map: RiverMap
    proj: LocalProjection
    field: ChannelField
    current_max_mps: float = 0.5

    @classmethod
    def load(cls, path: str | Path, current_max_mps: float = 0.5) -> River:
        rmap = load_water_polygon(path)
        proj = rmap.projection
        water = rmap.water_local
        sx, sy = proj.to_local(*rmap.start_lonlat)
        end = None
        if rmap.end_lonlat is not None:
            ex, ey = proj.to_local(*rmap.end_lonlat)
            end = (float(ex), float(ey))
        field = ChannelField(water, (float(sx), float(sy)), end)
        return cls(rmap, proj, field, current_max_mps)

    def current(self, x: float, y: float) -> tuple[float, float]:
        """Surface current (east, north) m/s: downstream, strongest mid-channel."""
        f = self.field
        # Grid-interpolated centrality: exact bank distance is not needed for a current.
        half = f.sample_scalar(f.half_width_m, x, y)
        if not half > 0.0:
            return 0.0, 0.0
        cen = min(1.0, max(0.0, f.sample_scalar(f.dist_bank_m, x, y) / half))
        if cen <= 0.0:
            return 0.0, 0.0
        fx = f.sample_scalar(f.flow_x, x, y)
        fy = f.sample_scalar(f.flow_y, x, y)
        n = math.hypot(fx, fy)
        if n < 1e-9:
            return 0.0, 0.0
        # The planner's profile (missions/planner/current.py, profile:V): Manning's u ∝ d^(2/3)
        # on a parabolic bed, d ∝ 1 − η² with η = 1 − centrality, so (cen·(2 − cen))^(2/3):
        # zero at the banks, flat near the middle.
        speed = self.current_max_mps * (cen * (2.0 - cen)) ** (2.0 / 3.0)
        return speed * fx / n, speed * fy / n

    def nearest_water_start(self) -> tuple[float, float]:
        """A point in the water near the upstream end (the default home)."""
        sx, sy = self.proj.to_local(*self.map.start_lonlat)
        return _nearest_deep_point(self.field, float(sx), float(sy))


def _nearest_deep_point(f: ChannelField, x: float, y: float) -> tuple[float, float]:
    """The mid-channel cell nearest to (x, y), so a boat placed there floats freely."""
    ii, jj = np.nonzero(f.wet & (f.dist_bank_m > 0.6 * f.half_width_m))
    if ii.size == 0:
        ii, jj = np.nonzero(f.wet)
    cx = f.x0 + jj * f.cell_m
    cy = f.y0 + ii * f.cell_m
    k = int(np.argmin((cx - x) ** 2 + (cy - y) ** 2))
    return float(cx[k]), float(cy[k])


def _max_filter(a: FloatArray, r: int, axis: int) -> FloatArray:
    """Running maximum over a window of 2r+1 cells along one axis (NaN-free input)."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (r, r)
    p = np.pad(a, pad, constant_values=0.0)
    win = np.lib.stride_tricks.sliding_window_view(p, 2 * r + 1, axis=axis)
    return np.asarray(win.max(axis=-1))


def _nanmean2(a: FloatArray, b: FloatArray) -> FloatArray:
    fa, fb = np.isfinite(a), np.isfinite(b)
    s = np.where(fa, a, 0.0) + np.where(fb, b, 0.0)
    n = fa.astype(float) + fb.astype(float)
    return np.where(n > 0, s / np.where(n > 0, n, 1.0), 0.0)


def _box3(a: FloatArray) -> FloatArray:
    p = np.pad(a, 1, mode="edge")
    out = np.zeros_like(a)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            out += p[di:di + a.shape[0], dj:dj + a.shape[1]]
    return out / 9.0
