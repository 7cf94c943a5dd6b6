"""Write the gap plan as a plan file (docs/contracts.md), from the source plan.

The gap plan keeps the source plan's water (geofence), map provenance and
parameters, so it opens and validates like any other plan; the mission items,
their roles, the survey lines and the metrics are the gap route's.
"""

from __future__ import annotations

import copy
import datetime as dt
import json
from importlib import metadata
from typing import Any

from missions.survey.fill import FillRoute
from missions.survey.frame import UtmFrame
from missions.survey.plans import SurveyPlan


def _software() -> str:
    try:
        return f"riverine {metadata.version('riverine')}"
    except metadata.PackageNotFoundError:
        return "riverine"


def fill_plan_doc(
    plan: SurveyPlan,
    route: FillRoute,
    frame: UtmFrame,
    metrics: dict[str, Any],
    *,
    source_logs: list[str],
    end_behaviour: str,
) -> dict[str, Any]:
    lon, lat = frame.to_lonlat(route.xy[:, 0], route.xy[:, 1])
    slon, slat = frame.to_lonlat(*route.start_xy)
    doc = copy.deepcopy(plan.doc)
    mission = doc.setdefault("mission", {})
    mission["items"] = [
        {
            "type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": k + 1,
            "frame": 3, "params": [0, 0, 0, None, round(float(la), 8), round(float(lo), 8), 0],
            "Altitude": 0, "AltitudeMode": 1, "AMSLAltAboveTerrain": None,
        }
        for k, (lo, la) in enumerate(zip(lon, lat, strict=True))
    ]
    mission["plannedHomePosition"] = [round(float(slat), 8), round(float(slon), 8), 0]
    rv = doc.setdefault("riverine", {})
    rv["format_version"] = rv.get("format_version", 1)
    rv["software"] = _software()
    rv["created_utc"] = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    params = dict(rv.get("parameters") or {})
    params["start_lonlat"] = [round(float(slon), 8), round(float(slat), 8)]
    params["end_behaviour"] = end_behaviour
    params["end_lonlat"] = params["start_lonlat"] if end_behaviour == "return" else None
    params["fill"] = {
        "source_plan": plan.source,
        "source_logs": source_logs,
        "source_lines": [s.source_line for s in route.stretches],
    }
    rv["parameters"] = params
    rv["items"] = [
        {"role": role, "line": line} for role, line in zip(route.roles, route.line_of_item, strict=True)
    ]
    lines = []
    for i, s in enumerate(route.stretches):
        idx = [k for k, ln in enumerate(route.line_of_item) if ln == i]
        # The line starts at the waypoint where the boat enters it (the item before its first survey leg).
        lines.append(
            {"id": i, "first_item": idx[0] - 1, "last_item": idx[-1], "length_m": round(s.length_m, 1)}
        )
    rv["lines"] = lines
    rv["metrics"] = metrics
    return doc


def plan_json_bytes(doc: dict[str, Any]) -> bytes:
    return (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()



