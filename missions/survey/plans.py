"""What the post-survey products need from a plan file (docs/contracts.md).

Plans are read with ``missions.planfile`` (the contract's one reader and
writer); this module adds the geometry: the water polygon (geofence), the
waypoints as arrays and each survey line as a polyline.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Polygon

from missions import planfile
from missions.errors import PlanFileError
from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SurveyPlan:
    source: str
    plan: planfile.Plan
    water_wgs84: Polygon
    lon: FloatArray
    lat: FloatArray

    @property
    def lines(self) -> tuple[planfile.SurveyLine, ...]:
        return self.plan.lines

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(it.role for it in self.plan.items)

    @property
    def footprint_m(self) -> float | None:
        return _opt_float(self.plan.parameters.get("footprint_m"))

    @property
    def spacing_m(self) -> float | None:
        return _opt_float(self.plan.parameters.get("spacing_m"))

    @property
    def margin_m(self) -> float | None:
        return _opt_float(self.plan.parameters.get("margin_m"))

    @property
    def start_lonlat(self) -> tuple[float, float]:
        return self.plan.start_lonlat

    @property
    def covered_area_pct(self) -> float | None:
        return _opt_float(self.plan.metrics.get("covered_area_pct"))

    def line_geometry_wgs84(self, line: planfile.SurveyLine) -> LineString:
        sl = slice(line.first_item, line.last_item + 1)
        return LineString(np.column_stack([self.lon[sl], self.lat[sl]]))


def _opt_float(v: object) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def from_plan(plan: planfile.Plan, source: str) -> SurveyPlan:
    if not plan.fence_inclusion or len(plan.fence_inclusion[0]) < 3:
        raise PlanFileError(source, "geoFence.polygons", "no inclusion polygon (the water)")
    outer = [(lon, lat) for lat, lon in plan.fence_inclusion[0]]
    holes = [[(lon, lat) for lat, lon in ring] for ring in plan.fence_exclusion if len(ring) >= 3]
    water = Polygon(outer, holes)
    if not water.is_valid:
        water = water.buffer(0)
    if not plan.items:
        raise PlanFileError(source, "mission.items", "no waypoint")
    n = len(plan.items)
    for i, ln in enumerate(plan.lines):
        if not 0 <= ln.first_item <= ln.last_item < n:
            raise PlanFileError(
                source, f"riverine.lines[{i}]",
                f"items {ln.first_item}..{ln.last_item} outside mission.items (0..{n - 1})",
            )
    return SurveyPlan(
        source=source,
        plan=plan,
        water_wgs84=water,
        lon=np.array([it.lon for it in plan.items], float),
        lat=np.array([it.lat for it in plan.items], float),
    )


def parse_plan(text: str, source: str) -> SurveyPlan:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise SurveyInputError(f"{source}: line {err.lineno}: not JSON: {err.msg}") from err
    return from_plan(planfile.from_json(doc, source), source)


def read_plan(path: str | Path) -> SurveyPlan:
    return from_plan(planfile.read_plan(path), str(path))
