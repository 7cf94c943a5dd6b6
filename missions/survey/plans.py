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


def merge_plans(plans: list[planfile.Plan], source: str) -> planfile.Plan:
    """Several boats' plans of one reach (``riverine plan --boats N``) as one survey's plan:
    every boat's items and lines one after the other (line ids made distinct), the fence
    the union of their fences (inside any inclusion ring, outside every island), the
    seams' crosslines all listed. Legs are split again for the first plan's capacity."""
    first = plans[0]
    items: list[planfile.PlanItem] = []
    lines: list[planfile.SurveyLine] = []
    crosslines: list[int] = []
    next_id = 0
    for p in plans:
        off = len(items)
        ids = {ln.id: next_id + k for k, ln in enumerate(p.lines)}
        items.extend(replace(it, line=ids.get(it.line) if it.line is not None else None) for it in p.items)
        lines.extend(planfile.SurveyLine(ids[ln.id], ln.first_item + off, ln.last_item + off, ln.length_m)
                     for ln in p.lines)
        cl = p.parameters.get("crosslines")
        if isinstance(cl, dict):
            crosslines.extend(ids[i] for i in cl.get("lines", []) if i in ids)
        next_id += len(p.lines)
    params = {**first.parameters, "fleet": {**(first.parameters.get("fleet") or {}), "merged": len(plans)}}
    if crosslines:
        params["crosslines"] = {"pct": None, "lines": crosslines, "at": "seams"}
    return replace(first, items=tuple(items), lines=tuple(lines), parameters=params, legs=(),
                   fence_inclusion=tuple(r for p in plans for r in p.fence_inclusion),
                   fence_exclusion=tuple(r for p in plans for r in p.fence_exclusion),
                   metrics={"warnings": []}, source=source, text="")


def plan_of_logs(texts: tuple[str, ...] | list[str], logs: list[str]) -> SurveyPlan:
    """The plan the logs were flown to: the first log's; when the logs are several boats'
    of one fleet plan (``parameters.fleet``, one reach), all their plans merged."""
    distinct = list(dict.fromkeys(texts))
    first = parse_plan(distinct[0], f"{logs[0]}:plan.plan")
    if len(distinct) == 1 or not isinstance(first.plan.parameters.get("fleet"), dict):
        return first
    reach = first.plan.parameters["fleet"].get("reach", {}).get("sha256")
    plans = [first.plan]
    for k, text in enumerate(distinct[1:], 1):
        p = planfile.parse_plan(text, f"{logs[min(k, len(logs) - 1)]}:plan.plan")
        fl = p.parameters.get("fleet")
        if isinstance(fl, dict) and fl.get("reach", {}).get("sha256") == reach:
            plans.append(p)
    if len(plans) == 1:
        return first
    plans.sort(key=lambda p: int(p.parameters["fleet"].get("boat", 0)))
    source = f"{len(plans)} boats' plans of {first.plan.map.get('source', '?')}"
    return from_plan(merge_plans(plans, source), source)
