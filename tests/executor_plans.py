"""Synthetic plan files for the executor's tests (not a test module).

A straight reach in a local frame: water from x = 0..length, y = 0..width,
optionally with an island; survey lines parallel to the banks with a vertex
every ``vertex_step_m``, joined by turns. Written to the plan-file contract in
docs/contracts.md, so it does not depend on the planner.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from missions.river.geo import LocalProjection

LON0, LAT0 = 8.6900, 49.4100


def make_plan_doc(
    *,
    length_m: float = 300.0,
    width_m: float = 80.0,
    spacing_m: float = 20.0,
    margin_m: float = 10.0,
    vertex_step_m: float = 50.0,
    n_lines: int | None = None,
    lon0: float = LON0,
    lat0: float = LAT0,
    island: bool = False,
    origin_xy: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    proj = LocalProjection(lon0, lat0)
    ox, oy = origin_xy

    def ll(x: float, y: float) -> list[float]:
        lon, lat = proj.to_wgs84(x + ox, y + oy)
        return [float(lat), float(lon)]

    xs0, xs1 = margin_m, length_m - margin_m
    ys = []
    y = margin_m
    while y <= width_m - margin_m + 1e-9:
        ys.append(y)
        y += spacing_m
    if n_lines is not None:
        ys = ys[:n_lines]
    items: list[dict[str, Any]] = []
    roles: list[dict[str, Any]] = []
    lines: list[dict[str, Any]] = []
    for li, y in enumerate(ys):
        a, b = (xs0, xs1) if li % 2 == 0 else (xs1, xs0)
        nseg = max(1, math.ceil(abs(b - a) / vertex_step_m))
        first = len(items)
        for s in range(nseg + 1):
            x = a + (b - a) * s / nseg
            lat, lon = ll(x, y)
            items.append(
                {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": len(items) + 1,
                 "frame": 3, "params": [0, 0, 0, None, lat, lon, 0], "Altitude": 0,
                 "AltitudeMode": 1, "AMSLAltAboveTerrain": None}
            )
            if s == 0:
                roles.append({"role": "transit" if li == 0 else "turn", "line": None})
            else:
                roles.append({"role": "survey", "line": li})
        lines.append({"id": li, "first_item": first, "last_item": len(items) - 1,
                      "length_m": abs(b - a)})
    outer = [ll(0, 0), ll(length_m, 0), ll(length_m, width_m), ll(0, width_m)]
    polygons: list[dict[str, Any]] = [{"version": 1, "inclusion": True, "polygon": outer}]
    if island:
        cx, cy = length_m / 2, width_m / 2
        polygons.append({"version": 1, "inclusion": False, "polygon": [
            ll(cx - 15, cy - 4), ll(cx + 15, cy - 4), ll(cx + 15, cy + 4), ll(cx - 15, cy + 4)]})
    home = ll(2.0, 2.0)
    return {
        "fileType": "Plan", "version": 1, "groundStation": "Riverine",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 11, "cruiseSpeed": 2.0,
                    "hoverSpeed": 2.0, "plannedHomePosition": [home[0], home[1], 0], "items": items},
        "geoFence": {"version": 2, "circles": [], "polygons": polygons},
        "rallyPoints": {"version": 2, "points": []},
        "riverine": {
            "format_version": 1, "software": "tests", "created_utc": "2026-12-14T01:00:00Z",
            "pattern": "lcover",
            "parameters": {"spacing_m": spacing_m, "footprint_m": spacing_m, "margin_m": margin_m,
                           "start_lonlat": [lon0, lat0], "end_lonlat": None,
                           "end_behaviour": "far_end"},
            "map": {"source": "synthetic", "sha256": "0" * 64, "kind": "polygon",
                    "crs": "local", "attribution": "tests"},
            "items": roles,
            "lines": lines,
            "metrics": {},
        },
    }


def write_plan(path: Path, doc: dict[str, Any] | None = None, **kw: Any) -> Path:
    path.write_text(json.dumps(doc if doc is not None else make_plan_doc(**kw), indent=1))
    return path


def demo_reach_plan() -> dict[str, Any]:
    """A short survey (about 0.6 km) in the water of the demo's Neckar reach."""
    from shapely.geometry import Point, shape

    from onboard.cli.demo import DEMO_MAP

    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    doc = make_plan_doc(length_m=160, width_m=36, spacing_m=16, margin_m=10,
                        vertex_step_m=40, lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2,
                        origin_xy=(-80, -18))
    water = shape(feature["geometry"])
    for it in doc["mission"]["items"]:
        lat, lon = it["params"][4], it["params"][5]
        assert water.contains(Point(lon, lat)), "test plan must be in the river"
    return doc
