"""The river's surface current, for timing and ordering a plan (docs/planner.md, "Current").

``--current SPEC``:

- ``uniform:V`` — V m/s everywhere, along the river's downstream direction (v_s → far
  end; a negative V flows towards v_s). A bare number is the same.
- ``profile:V`` — fastest in the thalweg, V m/s there: across each cross-section the
  speed is V·(d/d_max)^(2/3), d the depth (Manning's law at one slope and roughness:
  u ∝ d^(2/3)), the bed assumed parabolic bank to bank, d ∝ 1 − η² (η from −1 at the
  right bank to 1 at the left): V·(1 − η²)^(2/3).
- ``profile:V:DEPTH.tif`` — the same rule with d from a previous survey's depth map
  (``riverine survey map`` writes one: band 1 depth in metres, NaN where unsurveyed);
  where the map has no depth on a cross-section the parabolic bed stands in.
- ``grid:FILE.tif`` — a gridded velocity GeoTIFF: two bands, east and north m/s, in a
  projected CRS (metres; the ProjectedCSType key) or WGS84 (GeographicType 4326), with
  ModelPixelScale and ModelTiepoint; NaN is no data. It must cover the reach.

Everything here is in the planner's local frame (x east, y north, metres).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import shapely

from missions.errors import BadInputError
from missions.planner.frame import INSET_M, ReachFrame
from missions.river.geo import FloatArray, LocalProjection

KINDS = ("uniform", "profile", "grid")
#: Samples across each cross-section of the profile's shape.
PROFILE_SAMPLES = 33
#: Manning's exponent: depth-averaged speed ∝ depth^(2/3) at one slope and roughness.
DEPTH_EXPONENT = 2.0 / 3.0


@dataclass(frozen=True)
class CurrentSpec:
    kind: str
    speed_mps: float = 0.0
    path: str | None = None

    @classmethod
    def parse(cls, text: str, field: str = "--current", source: str = "command line") -> CurrentSpec:
        """``uniform:V``, ``V``, ``profile:V``, ``profile:V:DEPTH.tif`` or ``grid:FILE.tif``."""
        def bad(why: str) -> BadInputError:
            return BadInputError(source, field, f"{text!r}: {why}")

        head, _, rest = text.partition(":")
        kind = head.strip().lower()
        if kind not in KINDS:
            try:
                float(text)
            except ValueError as err:
                raise bad("expected uniform:V, profile:V, profile:V:DEPTH.tif or grid:FILE.tif") from err
            kind, rest = "uniform", text
        if kind == "grid":
            if not rest:
                raise bad("grid: needs the velocity GeoTIFF's path (grid:FILE.tif)")
            return cls("grid", 0.0, rest)
        num, _, path = rest.partition(":")
        try:
            v = float(num)
        except ValueError as err:
            raise bad(f"{num!r} is not a speed in m/s") from err
        if not math.isfinite(v):
            raise bad("the speed must be a finite number of m/s")
        if kind == "profile":
            if v < 0:
                raise bad("a profile's thalweg speed must be zero or positive (use uniform:-V for a river "
                          "flowing towards v_s)")
            return cls("profile", v, path or None)
        if path:
            raise bad("uniform:V takes no file")
        return cls("uniform", v, None)

    def text(self) -> str:
        if self.kind == "grid":
            return f"grid:{self.path}"
        return f"{self.kind}:{self.speed_mps:g}" + (f":{self.path}" if self.path else "")


class Current(Protocol):
    """(N, 2) local points → (N, 2) east, north m/s."""

    def at(self, pts: FloatArray) -> FloatArray: ...


@dataclass
class StillWater:
    def at(self, pts: FloatArray) -> FloatArray:
        return np.zeros((len(pts), 2))


@dataclass
class SectionCurrent:
    """A current set by cross-section: the downstream direction of the nearest station's
    chord and a speed that varies across it (uniform, or the profile's shape)."""

    centres: FloatArray  # (S, 2)
    tangents: FloatArray  # (S, 2) unit, downstream
    normals: FloatArray  # (S, 2) unit, to the left bank
    t_lo: FloatArray  # (S,) chord's right bank (water, not free)
    t_hi: FloatArray  # (S,) chord's left bank
    shape: FloatArray  # (S, PROFILE_SAMPLES) speed / speed_mps across η = −1 … 1
    speed_mps: float

    def at(self, pts: FloatArray) -> FloatArray:
        pts = np.asarray(pts, float).reshape(-1, 2)
        if not len(pts):
            return np.zeros((0, 2))
        # The cross-section a point is on: the station whose centre is nearest (an STRtree of
        # the centres, built once; on a bend's outer bank that may be a station or two off).
        best = np.asarray(self._tree.query_nearest(shapely.points(pts), all_matches=False)[1], int)
        t = np.einsum("nj,nj->n", pts - self.centres[best], self.normals[best])
        lo, hi = self.t_lo[best], self.t_hi[best]
        eta = np.clip((2.0 * t - (lo + hi)) / np.maximum(hi - lo, 1e-9), -1.0, 1.0)
        pos = (eta + 1.0) / 2.0 * (PROFILE_SAMPLES - 1)
        j0 = np.clip(np.floor(pos).astype(int), 0, PROFILE_SAMPLES - 2)
        f = pos - j0
        sh = self.shape[best, j0] * (1 - f) + self.shape[best, j0 + 1] * f
        out: FloatArray = (self.speed_mps * sh)[:, None] * self.tangents[best]
        return out

    @functools.cached_property
    def _tree(self) -> Any:
        return shapely.STRtree(shapely.points(self.centres))

    @property
    def max_speed_mps(self) -> float:
        return abs(self.speed_mps) * float(self.shape.max(initial=0.0))


@dataclass
class GridCurrent:
    east: FloatArray  # (ny, nx), row 0 north
    north: FloatArray
    x0: float  # grid CRS coordinates of the first cell's centre
    y0: float
    dx: float
    dy: float  # positive; rows go south
    to_grid: Any  # pyproj Transformer local → grid CRS
    source: str

    def sample(self, pts: FloatArray) -> FloatArray:
        gx, gy = self.to_grid.transform(pts[:, 0], pts[:, 1])
        fj = (np.asarray(gx) - self.x0) / self.dx
        fi = (self.y0 - np.asarray(gy)) / self.dy
        ny, nx = self.east.shape
        inside = (fj >= 0) & (fj <= nx - 1) & (fi >= 0) & (fi <= ny - 1)
        j0 = np.clip(np.floor(fj).astype(int), 0, max(nx - 2, 0))
        i0 = np.clip(np.floor(fi).astype(int), 0, max(ny - 2, 0))
        tx = np.clip(fj - j0, 0, 1)
        ty = np.clip(fi - i0, 0, 1)
        j1 = np.minimum(j0 + 1, nx - 1)
        i1 = np.minimum(i0 + 1, ny - 1)
        out = np.empty((len(pts), 2))
        for c, g in enumerate((self.east, self.north)):
            v = (g[i0, j0] * (1 - tx) * (1 - ty) + g[i0, j1] * tx * (1 - ty)
                 + g[i1, j0] * (1 - tx) * ty + g[i1, j1] * tx * ty)
            out[:, c] = np.where(inside, v, np.nan)
        return out

    def at(self, pts: FloatArray) -> FloatArray:
        v = self.sample(np.asarray(pts, float).reshape(-1, 2))
        return np.nan_to_num(v, nan=0.0)


def station_geometry(frame: ReachFrame) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Centres, downstream tangents, left normals and the chords' water extent (t_lo, t_hi)."""
    sts = frame.stations
    centres = np.asarray([st.centre for st in sts], float)
    normals = np.asarray([st.normal for st in sts], float)
    tangents = np.column_stack([normals[:, 1], -normals[:, 0]])
    pad = frame.margin_m + INSET_M
    t_lo = np.asarray([st.intervals[0][0] - pad for st in sts], float)
    t_hi = np.asarray([st.intervals[-1][1] + pad for st in sts], float)
    return centres, tangents, normals, t_lo, t_hi


def parabolic_shape() -> FloatArray:
    eta = np.linspace(-1.0, 1.0, PROFILE_SAMPLES)
    out: FloatArray = np.clip(1.0 - eta**2, 0.0, 1.0) ** DEPTH_EXPONENT
    return out


def build_current(spec: CurrentSpec | None, frame: ReachFrame, projection: LocalProjection,
                  field: str = "--current") -> Current:
    """The current of ``spec`` on this reach (StillWater for None)."""
    if spec is None:
        return StillWater()
    if spec.kind == "grid":
        assert spec.path is not None
        return _grid_current(spec.path, frame, projection, field)
    centres, tangents, normals, t_lo, t_hi = station_geometry(frame)
    n = len(centres)
    if spec.kind == "uniform":
        shape = np.ones((n, PROFILE_SAMPLES))
    else:
        shape = np.tile(parabolic_shape(), (n, 1))
        if spec.path is not None:
            shape = _depth_shapes(spec.path, centres, normals, t_lo, t_hi, shape, projection, field)
    return SectionCurrent(centres, tangents, normals, t_lo, t_hi, shape, spec.speed_mps)


def max_speed_mps(current: Current, frame: ReachFrame) -> float:
    """The fastest current anywhere on the reach's cross-sections (sampled on their chords)."""
    if isinstance(current, StillWater):
        return 0.0
    if isinstance(current, SectionCurrent):
        return current.max_speed_mps
    pts = _chord_points(frame, 17)
    v = current.at(pts)
    return float(np.hypot(v[:, 0], v[:, 1]).max(initial=0.0))


def _chord_points(frame: ReachFrame, k: int) -> FloatArray:
    out = []
    for st in frame.stations:
        for a, b in st.intervals:
            for t in np.linspace(a, b, k):
                out.append(st.point(float(t)))
    return np.asarray(out, float)


# -- GeoTIFFs -----------------------------------------------------------------------------

TAG_PIXEL_SCALE, TAG_TIEPOINT, TAG_GEOKEYS = 33550, 33922, 34735
KEY_GEOGRAPHIC, KEY_PROJECTED = 2048, 3072


def read_geotiff_bands(path: str, field: str) -> tuple[FloatArray, tuple[float, float, float, float], str]:
    """(bands (B, ny, nx), (x0, y0, dx, dy) of the first cell's centre, "EPSG:n")."""
    import tifffile

    p = Path(path)
    if not p.is_file():
        raise BadInputError(path, field, "no such file")
    try:
        with tifffile.TiffFile(p) as tif:
            page = tif.pages[0]
            tags = {t.code: t.value for t in page.tags.values()}  # type: ignore[union-attr]
            data = np.asarray(tif.asarray(), float)
    except (OSError, ValueError, tifffile.TiffFileError) as err:
        raise BadInputError(path, field, f"not a readable GeoTIFF ({err})") from err
    if TAG_PIXEL_SCALE not in tags or TAG_TIEPOINT not in tags:
        raise BadInputError(path, f"{field}: ModelPixelScale/ModelTiepoint", "missing: the file is not georeferenced")
    sx, sy = float(tags[TAG_PIXEL_SCALE][0]), float(tags[TAG_PIXEL_SCALE][1])
    tp = [float(v) for v in tags[TAG_TIEPOINT]]
    x_left = tp[3] - tp[0] * sx
    y_top = tp[4] + tp[1] * sy
    keys = list(tags.get(TAG_GEOKEYS, ()))
    epsg = None
    for k in range(4, len(keys) - 3, 4):
        if keys[k] in (KEY_PROJECTED, KEY_GEOGRAPHIC) and keys[k + 1] == 0:
            epsg = int(keys[k + 3])
    if epsg is None:
        raise BadInputError(path, f"{field}: GeoKeyDirectory", "no ProjectedCSType or GeographicType key")
    if data.ndim == 2:
        data = data[None]
    elif data.ndim == 3 and data.shape[-1] <= 4 and data.shape[0] > 4:
        data = np.moveaxis(data, -1, 0)  # contiguous (ny, nx, bands)
    return data, (x_left + sx / 2, y_top - sy / 2, sx, sy), f"EPSG:{epsg}"


def _transformer(projection: LocalProjection, crs: str) -> Any:
    from pyproj import CRS, Transformer

    return Transformer.from_crs(projection.crs, CRS.from_user_input(crs), always_xy=True)


def _grid_current(path: str, frame: ReachFrame, projection: LocalProjection, field: str) -> GridCurrent:
    data, (x0, y0, dx, dy), crs = read_geotiff_bands(path, field)
    if data.shape[0] != 2:
        raise BadInputError(path, f"{field}: bands", f"{data.shape[0]}: expected 2 (east, north m/s)")
    g = GridCurrent(data[0], data[1], x0, y0, dx, dy, _transformer(projection, crs), path)
    pts = _chord_points(frame, 9)
    v = g.sample(pts)
    miss = ~np.all(np.isfinite(v), axis=1)
    if miss.any():
        lon, lat = projection.to_wgs84(pts[miss, 0], pts[miss, 1])
        raise BadInputError(path, f"{field}: extent",
                            f"the grid does not cover the reach: {int(miss.sum())} of {len(pts)} points on its "
                            f"cross-sections have no velocity, e.g. ({float(lon[0]):.6f}, {float(lat[0]):.6f})")
    return g


def _depth_shapes(path: str, centres: FloatArray, normals: FloatArray, t_lo: FloatArray, t_hi: FloatArray,
                  shape: FloatArray, projection: LocalProjection, field: str) -> FloatArray:
    data, (x0, y0, dx, dy), crs = read_geotiff_bands(path, field)
    depth = GridCurrent(data[0], data[0], x0, y0, dx, dy, _transformer(projection, crs), path)
    eta = np.linspace(-1.0, 1.0, PROFILE_SAMPLES)
    t = (t_lo[:, None] + t_hi[:, None]) / 2 + eta[None, :] * (t_hi - t_lo)[:, None] / 2
    pts = centres[:, None, :] + t[..., None] * normals[:, None, :]
    d = depth.sample(pts.reshape(-1, 2))[:, 0].reshape(t.shape)
    d = np.where(np.isfinite(d) & (d > 0), d, np.nan)
    out = shape.copy()
    have = np.isfinite(d).sum(axis=1) >= PROFILE_SAMPLES // 2
    if not have.any():
        raise BadInputError(path, f"{field}: extent", "the depth map has no depth on any cross-section of the reach")
    rows = np.nonzero(have)[0]
    dmax = np.zeros(len(d))
    dmax[rows] = np.nanmax(d[rows], axis=1)
    for r in rows:
        prof = (d[r] / dmax[r]) ** DEPTH_EXPONENT
        out[r] = np.where(np.isfinite(prof), prof, shape[r])
    return out


def velocity_geotiff_bytes(east: FloatArray, north: FloatArray, x_left: float, y_top: float, cell_m: float,
                           epsg: int) -> bytes:
    """A two-band velocity GeoTIFF (east, north m/s) in a projected CRS, the ``grid:`` format."""
    import io

    import tifffile

    keys = [1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, KEY_PROJECTED, 0, 1, epsg]
    buf = io.BytesIO()
    tifffile.imwrite(buf, np.stack([east, north]).astype(np.float32), photometric="minisblack",
                     planarconfig="separate",
                     extratags=[(TAG_PIXEL_SCALE, 12, 3, (cell_m, cell_m, 0.0), True),
                                (TAG_TIEPOINT, 12, 6, (0.0, 0.0, 0.0, x_left, y_top, 0.0), True),
                                (TAG_GEOKEYS, 3, len(keys), tuple(keys), True)])
    return buf.getvalue()
