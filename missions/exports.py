"""Exports of a plan: Mission Planner ``QGC WPL 110``, GeoJSON and KML."""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import escape

from missions.errors import BadInputError
from missions.planfile import MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT, Plan, PlanItem

ROLE_COLOURS_KML = {"survey": "ffb46414", "turn": "ff00a5ff", "transit": "ff3c14dc"}  # aabbggrr


def _runs(plan: Plan) -> list[tuple[str, int | None, list[PlanItem]]]:
    """Consecutive items grouped by (role, line); each run includes the item before it."""
    out: list[tuple[str, int | None, list[PlanItem]]] = []
    items = plan.items
    for k in range(1, len(items)):
        key = (items[k].role, items[k].line)
        if out and (out[-1][0], out[-1][1]) == key:
            out[-1][2].append(items[k])
        else:
            out.append((key[0], key[1], [items[k - 1], items[k]]))
    return out


def to_wpl(plan: Plan) -> str:
    """QGC WPL 110: seq 0 is home (ArduPilot replaces it), waypoints from seq 1."""
    lines = ["QGC WPL 110"]
    hl, ho = plan.home
    lines.append(f"0\t1\t0\t{MAV_CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t{hl:.8f}\t{ho:.8f}\t0.000000\t1")
    for k, it in enumerate(plan.items, start=1):
        lines.append(f"{k}\t0\t{MAV_FRAME_GLOBAL_RELATIVE_ALT}\t{MAV_CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t"
                     f"{it.lat:.8f}\t{it.lon:.8f}\t0.000000\t1")
    return "\n".join(lines) + "\n"


def to_geojson(plan: Plan) -> str:
    feats: list[dict[str, object]] = []
    for role, line, its in _runs(plan):
        feats.append({"type": "Feature", "properties": {"role": role, "line": line},
                      "geometry": {"type": "LineString", "coordinates": [[i.lon, i.lat] for i in its]}})
    s = plan.start_lonlat
    feats.append({"type": "Feature", "properties": {"role": "start"},
                  "geometry": {"type": "Point", "coordinates": [s[0], s[1]]}})
    last = plan.items[-1]
    feats.append({"type": "Feature", "properties": {"role": "end"},
                  "geometry": {"type": "Point", "coordinates": [last.lon, last.lat]}})
    doc = {"type": "FeatureCollection", "properties": {"pattern": plan.pattern, "metrics": plan.metrics},
           "features": feats}
    return json.dumps(doc)


def to_kml(plan: Plan) -> str:
    styles = "".join(
        f'<Style id="{r}"><LineStyle><color>{c}</color><width>{3 if r == "survey" else 2}</width></LineStyle></Style>'
        for r, c in ROLE_COLOURS_KML.items()
    )
    marks = []
    for role, line, its in _runs(plan):
        coords = " ".join(f"{i.lon:.8f},{i.lat:.8f},0" for i in its)
        name = f"{role} {line}" if line is not None else role
        marks.append(f"<Placemark><name>{escape(name)}</name><styleUrl>#{role}</styleUrl>"
                     f"<LineString><tessellate>1</tessellate><coordinates>{coords}</coordinates></LineString></Placemark>")
    s = plan.start_lonlat
    marks.append(f"<Placemark><name>start (v_s)</name><Point><coordinates>{s[0]:.8f},{s[1]:.8f},0</coordinates></Point></Placemark>")
    last = plan.items[-1]
    marks.append(f"<Placemark><name>end</name><Point><coordinates>{last.lon:.8f},{last.lat:.8f},0</coordinates></Point></Placemark>")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
            f"<name>Riverine {escape(plan.pattern)} plan</name>{styles}{''.join(marks)}</Document></kml>\n")


def export_bytes(plan: Plan, path: str | Path) -> bytes:
    """The export for ``path``'s suffix: .waypoints/.txt (WPL 110), .geojson/.json, .kml."""
    suffix = Path(path).suffix.lower()
    if suffix in (".waypoints", ".txt", ".wpl"):
        return to_wpl(plan).encode()
    if suffix in (".geojson", ".json"):
        return to_geojson(plan).encode()
    if suffix == ".kml":
        return to_kml(plan).encode()
    raise BadInputError(str(path), "--export", f"unknown export type {suffix!r}; expected .waypoints, .geojson or .kml")
