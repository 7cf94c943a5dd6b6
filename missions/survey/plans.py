"""What the post-survey products need from a plan file (docs/contracts.md).

Plans are read with ``missions.plans.planfile`` (the one plan model, reader and
writer); :class:`SurveyPlan` is a view of that ``Plan`` with what the products
ask for: the water (``flyable.fence_water``, in lon/lat), the waypoints as
arrays and each survey line as a polyline.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString
from shapely.geometry.base import BaseGeometry

from missions.plans import flyable, planfile

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SurveyPlan:
    source: str
    plan: planfile.Plan
    water_wgs84: BaseGeometry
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
    """The survey's view of a plan read by :mod:`missions.plans.planfile` (which checked it)."""
    water = flyable.fence_water(replace(plan, source=source), local=False, repair=True)
    return SurveyPlan(
        source=source,
        plan=plan,
        water_wgs84=water,
        lon=np.array([it.lon for it in plan.items], float),
        lat=np.array([it.lat for it in plan.items], float),
    )


def parse_plan(text: str, source: str) -> SurveyPlan:
    """A plan's text (the one attached to an MCAP log): :func:`missions.plans.planfile.parse_plan`."""
    return from_plan(planfile.parse_plan(text, source), source)


def read_plan(path: str | Path) -> SurveyPlan:
    return from_plan(planfile.read_plan(path), str(path))
