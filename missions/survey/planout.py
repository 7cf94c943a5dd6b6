"""The gap plan as a plan file, built with ``missions.plans.planfile`` (the contract's writer).

The gap plan keeps the source plan's water (geofence), map provenance, pattern
and parameters, so it opens and validates like any other plan; the mission
items, their roles, the survey lines and the metrics are the gap route's, and
``parameters.fill`` records what it fills (source plan, logs, source lines).
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

import numpy as np

from missions.plans import planfile
from missions.survey.fill import FillRoute
from missions.survey.frame import UtmFrame
from missions.survey.plans import SurveyPlan


def _software() -> str:
    try:
        return f"riverine {metadata.version('riverine')}"
    except metadata.PackageNotFoundError:
        return "riverine"


def fill_plan(
    source: SurveyPlan,
    route: FillRoute,
    frame: UtmFrame,
    metrics: dict[str, Any],
    *,
    source_logs: list[str],
    footprint_m: float | None = None,
) -> planfile.Plan:
    lon, lat = frame.to_lonlat(route.xy[:, 0], route.xy[:, 1])
    slon, slat = frame.to_lonlat(*route.start_xy)
    start = [round(float(slon), 8), round(float(slat), 8)]
    items = tuple(
        planfile.PlanItem(float(la), float(lo), role, line)
        for la, lo, role, line in zip(lat, lon, route.roles, route.line_of_item, strict=True)
    )
    path = np.vstack([np.asarray(route.start_xy)[None, :], route.xy])
    legs = np.hypot(*np.diff(path, axis=0).T).tolist()
    params = dict(source.plan.parameters)
    params["start_lonlat"] = start
    if footprint_m is not None and "footprint_m" not in params:
        # The source plan had none (no riverine block): keep the one the fill used.
        params["footprint_m"] = footprint_m
    params["end_behaviour"] = "return" if route.returns else "far_end"
    params["end_lonlat"] = start if route.returns else None
    params["fill"] = {
        "source_plan": source.source,
        "source_logs": source_logs,
        "source_lines": [s.source_line for s in route.stretches],
    }
    return planfile.Plan(
        items=items,
        pattern=source.plan.pattern,
        parameters=params,
        map=dict(source.plan.map),
        metrics=metrics,
        fence_inclusion=source.plan.fence_inclusion,
        fence_exclusion=source.plan.fence_exclusion,
        home=(float(slat), float(slon)),
        cruise_speed_mps=source.plan.cruise_speed_mps,
        software=_software(),
        lines=planfile.survey_lines(items, legs),
    )
