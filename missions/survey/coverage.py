"""Coverage achieved: where the sounder delivered valid data, against the plan.

The swath of a sounding run is the valid track widened by half the footprint on
each side (the planner's definition of coverage, so the two figures compare);
only consecutive valid soundings close in time and space make a swath, so a
sounder that was silent or flagging its data leaves a hole however the boat flew.
A survey line counts as flown where the GPS track ran within half a footprint
of it, and as sounded where the valid track did.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, MultiLineString, MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from missions.survey.depthmap import track_lines
from missions.survey.errors import SurveyInputError
from missions.survey.frame import UtmFrame
from missions.survey.logs import SurveyLog
from missions.survey.plans import SurveyPlan

# A line is "sounded" when at least this share of it has valid data; "flown with
# the sonar off" when, for at least SONAR_OFF_SHARE of it, the boat ran along it
# (within a quarter footprint) at a time with no valid sounding within MAX_GAP_S;
# "not flown" when the boat came within half a footprint of less than
# NOT_FLOWN_SHARE of it. Judging "sonar off" from the track at the time, not
# from the swath, keeps a transit sounded alongside from hiding it.
SOUNDED_SHARE = 0.9
LINE_SOUNDED_FRACTION = 0.8  # of the half footprint
SONAR_OFF_SHARE = 0.5
NOT_FLOWN_SHARE = 0.5
# Breaks in the valid track: longer than this without a valid sounding is a hole.
MAX_GAP_S = 2.0
MAX_JUMP_M = 20.0


@dataclass(frozen=True, slots=True)
class Gap:
    area_m2: float
    centroid_xy: tuple[float, float]
    label_xy: tuple[float, float]  # a point inside the gap (a bend's centroid may not be)
    inside_lonlat: tuple[float, float]
    centroid_lonlat: tuple[float, float]
    bounds_lonlat: tuple[float, float, float, float]
    lines: tuple[int, ...]
    geometry_xy: Polygon

    def to_dict(self) -> dict[str, Any]:
        return {
            "area_m2": round(self.area_m2, 1),
            "centroid_lonlat": [round(v, 7) for v in self.centroid_lonlat],
            "inside_lonlat": [round(v, 7) for v in self.inside_lonlat],
            "bounds_lonlat": [round(v, 7) for v in self.bounds_lonlat],
            "lines": list(self.lines),
        }


@dataclass(frozen=True, slots=True)
class LineCoverage:
    id: int
    length_m: float
    flown_pct: float
    sounded_pct: float
    sonar_off_pct: float
    status: str  # "sounded" | "partial" | "sonar_off" | "not_flown"
    geometry_xy: LineString | None
    missing_xy: BaseGeometry | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "length_m": round(self.length_m, 1),
            "flown_pct": round(self.flown_pct, 1),
            "sounded_pct": round(self.sounded_pct, 1),
            "sonar_off_pct": round(self.sonar_off_pct, 1),
            "status": self.status,
        }


@dataclass(frozen=True, slots=True)
class CoverageReport:
    frame: UtmFrame
    footprint_m: float
    water_xy: BaseGeometry
    track_xy: BaseGeometry
    achieved_xy: BaseGeometry
    planned_xy: BaseGeometry | None
    gaps_xy: BaseGeometry
    water_area_m2: float
    achieved_area_m2: float
    achieved_pct_of_water: float
    planned_pct_of_water: float | None
    plan_metric_pct: float | None
    achieved_pct_of_planned: float | None
    gaps: tuple[Gap, ...]
    lines: tuple[LineCoverage, ...]
    n_soundings: int
    n_valid: int

    def to_dict(self) -> dict[str, Any]:
        def r(v: float | None) -> float | None:
            return None if v is None else round(v, 2)

        return {
            "footprint_m": self.footprint_m,
            "crs": f"EPSG:{self.frame.epsg}",
            "soundings": self.n_soundings,
            "valid_soundings": self.n_valid,
            "water_area_m2": round(self.water_area_m2, 1),
            "sounded_area_m2": round(self.achieved_area_m2, 1),
            "sounded_pct_of_water": r(self.achieved_pct_of_water),
            "planned_pct_of_water": r(self.planned_pct_of_water),
            "plan_metric_covered_area_pct": r(self.plan_metric_pct),
            "sounded_pct_of_planned": r(self.achieved_pct_of_planned),
            "gap_area_m2": round(sum(g.area_m2 for g in self.gaps), 1),
            "gaps": [g.to_dict() for g in self.gaps],
            "lines": [ln.to_dict() for ln in self.lines],
            "lines_sonar_off": [ln.id for ln in self.lines if ln.status == "sonar_off"],
            "lines_not_flown": [ln.id for ln in self.lines if ln.status == "not_flown"],
        }


def polygons(geom: BaseGeometry) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def _sonar_off_track(log: SurveyLog, fx: npt.NDArray[np.float64], fy: npt.NDArray[np.float64]) -> BaseGeometry:
    """The GPS track where no valid sounding came within ``MAX_GAP_S`` of the fix."""
    valid_t = np.sort(log.sounding_t_ns[log.sounding_ok])
    t = log.fix_t_ns
    if len(t) == 0:
        return MultiLineString([])
    if len(valid_t) == 0:
        gap = np.full(len(t), np.inf)
    else:
        i = np.searchsorted(valid_t, t)
        before = np.abs(t - valid_t[np.clip(i - 1, 0, len(valid_t) - 1)])
        after = np.abs(valid_t[np.clip(i, 0, len(valid_t) - 1)] - t)
        gap = np.minimum(before, after) / 1e9
    off = gap > MAX_GAP_S
    # Runs of consecutive "off" fixes, in the same file.
    parts = []
    edges = np.flatnonzero(np.diff(np.r_[0, off.astype(np.int8), 0]))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        for run in np.unique(log.fix_run[a:b]):
            sel = np.arange(a, b)[log.fix_run[a:b] == run]
            if len(sel) >= 2:
                parts.append(LineString(np.column_stack([fx[sel], fy[sel]])))
    return MultiLineString(parts).simplify(0.5)


def _fill_pinholes(geom: BaseGeometry, max_area_m2: float) -> BaseGeometry:
    """Drop holes smaller than ``max_area_m2``: a self-crossing track's artefacts, not gaps."""
    out = []
    for poly in polygons(geom):
        holes = [h for h in poly.interiors if Polygon(h).area >= max_area_m2]
        out.append(Polygon(poly.exterior, holes))
    return MultiPolygon(out) if len(out) != 1 else out[0]


def assess_coverage(
    log: SurveyLog,
    plan: SurveyPlan | None,
    *,
    footprint_m: float | None = None,
    min_gap_area_m2: float | None = None,
) -> CoverageReport:
    if footprint_m is None:
        footprint_m = (plan.footprint_m or plan.spacing_m) if plan is not None else None
    if footprint_m is None:
        raise SurveyInputError(
            "--footprint: not given and no plan (or the plan has no riverine.parameters.footprint_m)"
        )
    if footprint_m <= 0:
        raise SurveyInputError(f"--footprint: must be positive, got {footprint_m} m")
    half = footprint_m / 2.0
    lon, lat, _ = log.valid_soundings()
    frame = UtmFrame.for_lonlat(float(np.median(lon)), float(np.median(lat)))
    x, y = frame.to_xy(lon, lat)
    t = log.sounding_t_ns[log.sounding_ok]
    # Simplifying the track first keeps the buffer fast and free of the pinholes
    # that GPS jitter (decimetres, ping to ping) leaves in a buffered polyline;
    # 0.5 m is a tenth of a typical half-footprint.
    valid_track = track_lines(x, y, t, log.sounding_run[log.sounding_ok], max_gap_s=MAX_GAP_S, max_jump_m=MAX_JUMP_M).simplify(0.5)
    fx, fy = frame.to_xy(log.fix_longitude, log.fix_latitude)
    flown_track = track_lines(fx, fy, log.fix_t_ns, log.fix_run, max_gap_s=5.0, max_jump_m=50.0).simplify(0.5)
    swath = _fill_pinholes(valid_track.buffer(half, quad_segs=4), footprint_m**2 / 4.0)

    if plan is not None:
        water: BaseGeometry = frame.geometry_to_xy(plan.water_wgs84)
    else:
        water = flown_track.buffer(half, quad_segs=4).union(swath)
    achieved = swath.intersection(water)
    water_area = float(water.area)
    planned: BaseGeometry | None = None
    planned_pct = None
    of_planned = None
    gaps_geom: BaseGeometry = Polygon()
    lines: list[LineCoverage] = []
    if plan is not None:
        px, py = frame.to_xy(plan.lon, plan.lat)
        planned = LineString(np.column_stack([px, py])).buffer(half, quad_segs=4).intersection(water)
        planned_pct = 100.0 * planned.area / water_area
        of_planned = 100.0 * planned.intersection(achieved).area / max(planned.area, 1e-9)
        # Opening by a tenth of the footprint drops slivers between adjacent swaths.
        eps = footprint_m / 10.0
        gaps_geom = planned.difference(achieved).buffer(-eps).buffer(eps).intersection(planned)
        flown_band = flown_track.buffer(half, quad_segs=4)
        off_band = _sonar_off_track(log, fx, fy).buffer(footprint_m / 4.0, quad_segs=4)
        # A point of a line counts as sounded well inside a swath, not on its edge:
        # a transit flown alongside at half a footprint would otherwise "sound"
        # the line in noisy patches, and the fill would chop it into pieces.
        line_swath = valid_track.buffer(LINE_SOUNDED_FRACTION * half, quad_segs=4)
        for pl in plan.lines:
            geom = LineString(np.column_stack([px[pl.first_item : pl.last_item + 1], py[pl.first_item : pl.last_item + 1]]))
            length = float(geom.length)
            if length <= 0:
                continue
            flown = 100.0 * geom.intersection(flown_band).length / length
            sounded = 100.0 * geom.intersection(line_swath).length / length
            off = 100.0 * geom.intersection(off_band).length / length
            if sounded >= 100.0 * SOUNDED_SHARE:
                status = "sounded"
            elif off >= 100.0 * SONAR_OFF_SHARE:
                status = "sonar_off"
            elif flown < 100.0 * NOT_FLOWN_SHARE:
                status = "not_flown"
            else:
                status = "partial"
            missing = geom.difference(line_swath)
            lines.append(LineCoverage(pl.id, length, flown, sounded, off, status, geom, missing))
    min_area = min_gap_area_m2 if min_gap_area_m2 is not None else footprint_m**2
    gaps = []
    for poly in sorted(polygons(gaps_geom), key=lambda p: -p.area):
        if poly.area < min_area:
            continue
        c = poly.centroid
        ip = poly.representative_point()
        (clon, clat) = frame.to_lonlat(c.x, c.y)
        (ilon, ilat) = frame.to_lonlat(ip.x, ip.y)
        b = frame.geometry_to_lonlat(poly).bounds
        touching = tuple(ln.id for ln in lines if ln.geometry_xy is not None and ln.geometry_xy.intersects(poly))
        gaps.append(
            Gap(
                float(poly.area), (c.x, c.y), (ip.x, ip.y), (float(ilon), float(ilat)),
                (float(clon), float(clat)), tuple(b), touching, poly,
            )
        )
    kept: BaseGeometry = MultiPolygon([g.geometry_xy for g in gaps]) if gaps else Polygon()
    return CoverageReport(
        frame=frame,
        footprint_m=footprint_m,
        water_xy=water,
        track_xy=flown_track,
        achieved_xy=achieved,
        planned_xy=planned,
        gaps_xy=kept,
        water_area_m2=water_area,
        achieved_area_m2=float(achieved.area),
        achieved_pct_of_water=100.0 * float(achieved.area) / water_area,
        planned_pct_of_water=planned_pct,
        plan_metric_pct=plan.covered_area_pct if plan is not None else None,
        achieved_pct_of_planned=of_planned,
        gaps=tuple(gaps),
        lines=tuple(lines),
        n_soundings=len(log.sounding_ok),
        n_valid=log.n_valid,
    )
