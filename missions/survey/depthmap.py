"""From logs to a depth map: project, mask to the water, grid."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry

from missions.survey.errors import SurveyInputError
from missions.survey.frame import UtmFrame
from missions.survey.gridding import DEFAULT_BIN_M, DepthGrid, GridSpec, grid_depth
from missions.survey.logs import SurveyLog
from missions.survey.plans import SurveyPlan

FloatArray = npt.NDArray[np.float64]

# Without a plan the water is taken as the surveyed strip: the valid track widened
# by this much on each side.
TRACK_ONLY_HALF_WIDTH_M = 10.0


@dataclass(frozen=True, slots=True)
class DepthMap:
    grid: DepthGrid
    frame: UtmFrame
    water_xy: BaseGeometry
    track_xy: BaseGeometry
    x: FloatArray
    y: FloatArray
    z: FloatArray

    def node_lonlat(self) -> tuple[FloatArray, FloatArray]:
        gx, gy = self.grid.spec.centres()
        return self.frame.to_lonlat(gx, gy)


def track_lines(
    x: FloatArray,
    y: FloatArray,
    t_ns: npt.NDArray[np.int64],
    run: npt.NDArray[np.int64],
    *,
    max_gap_s: float,
    max_jump_m: float,
) -> BaseGeometry:
    """The track as lines, broken between files and wherever consecutive points are far apart."""
    if len(x) < 2:
        return MultiLineString([])
    gap = (
        (np.abs(np.diff(t_ns)) > max_gap_s * 1e9)
        | (np.hypot(np.diff(x), np.diff(y)) > max_jump_m)
        | (np.diff(run) != 0)
    )
    cuts = np.flatnonzero(gap) + 1
    parts = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(x)], strict=True):
        if b - a >= 2:
            parts.append(LineString(np.column_stack([x[a:b], y[a:b]])))
    return MultiLineString(parts)


def build_depth_map(
    log: SurveyLog,
    plan: SurveyPlan | None,
    *,
    resolution_m: float = 2.0,
    bin_m: float = DEFAULT_BIN_M,
    k: int = 32,
    max_distance_m: float = 20.0,
    progress: Callable[[int, int], None] | None = None,
) -> DepthMap:
    lon, lat, z = log.valid_soundings()
    frame = UtmFrame.for_lonlat(float(np.median(lon)), float(np.median(lat)))
    x, y = frame.to_xy(lon, lat)
    t = log.sounding_t_ns[log.sounding_ok]
    track = track_lines(x, y, t, log.sounding_run[log.sounding_ok], max_gap_s=2.0, max_jump_m=20.0)
    if plan is not None:
        water = frame.geometry_to_xy(plan.water_wgs84)
        if not shapely.intersects(water, shapely.multipoints(np.column_stack([x, y]))):
            raise SurveyInputError(
                f"{plan.source}: field geoFence: the plan's water does not contain any of the "
                f"{len(z)} soundings; is it the plan of this run?"
            )
    else:
        water = track.buffer(TRACK_ONLY_HALF_WIDTH_M)
    if resolution_m <= 0:
        raise SurveyInputError(f"--resolution: must be positive, got {resolution_m} m")
    minx, miny, maxx, maxy = water.bounds
    spec = GridSpec.covering(minx, miny, maxx, maxy, resolution_m)
    cells = spec.nx * spec.ny
    if cells > 50_000_000:
        raise SurveyInputError(
            f"--resolution: {resolution_m} m makes a {spec.nx} x {spec.ny} grid ({cells} cells); "
            "choose a coarser resolution"
        )
    gx, gy = spec.centres()
    mask = shapely.contains_xy(water, gx, gy)
    grid = grid_depth(x, y, z, spec, mask, bin_m=bin_m, k=k, max_distance_m=max_distance_m, progress=progress)
    return DepthMap(grid, frame, water, track, x, y, z)


def water_polygon_xy(water: BaseGeometry) -> list[Polygon]:
    """The water as a list of polygons (for drawing)."""
    if isinstance(water, Polygon):
        return [water]
    return [g for g in getattr(water, "geoms", []) if isinstance(g, Polygon)]
