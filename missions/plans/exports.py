"""Exports of a plan: Mission Planner ``QGC WPL 110``, GeoJSON and KML."""

from __future__ import annotations

import json
from pathlib import Path
from xml.sax.saxutils import escape

from missions.errors import BadInputError
from missions.plans.planfile import (
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    Plan,
    PlanItem,
)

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


def _markers(plan: Plan) -> list[tuple[str, str, float, float]]:
    """``(role, name, lon, lat)`` of the points a crew wants on the map: v_s and the end."""
    s = plan.start_lonlat
    last = plan.items[-1]
    return [("start", "start (v_s)", s[0], s[1]), ("end", "end", last.lon, last.lat)]


def to_geojson(plan: Plan) -> str:
    """The plan's legs as LineStrings, one feature per run of (role, line).

    Lines only: GIS tools read a GeoJSON file as one layer of one geometry type
    (``ogr2ogr`` to a Shapefile stops at the first Point among LineStrings), so
    the start and end markers go to their own file (:func:`markers_geojson`).
    """
    feats: list[dict[str, object]] = []
    for role, line, its in _runs(plan):
        feats.append({"type": "Feature", "properties": {"role": role, "line": line},
                      "geometry": {"type": "LineString", "coordinates": [[i.lon, i.lat] for i in its]}})
    doc = {"type": "FeatureCollection", "name": "lines",
           "properties": {"pattern": plan.pattern, "metrics": plan.metrics}, "features": feats}
    return json.dumps(doc)


def markers_geojson(plan: Plan) -> str:
    """The start (v_s) and end markers as Points, a layer of their own."""
    feats = [{"type": "Feature", "properties": {"role": role, "name": name},
              "geometry": {"type": "Point", "coordinates": [lon, lat]}}
             for role, name, lon, lat in _markers(plan)]
    return json.dumps({"type": "FeatureCollection", "name": "markers", "features": feats})


def markers_path(path: str | Path) -> Path:
    """Where the GeoJSON export's markers go: ``reach.geojson`` -> ``reach.markers.geojson``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.markers{p.suffix}")


def to_kml(plan: Plan) -> str:
    """Lines and markers in two folders, which GIS tools read as two layers ("lines", "markers")."""
    styles = "".join(
        f'<Style id="{r}"><LineStyle><color>{c}</color><width>{3 if r == "survey" else 2}</width></LineStyle></Style>'
        for r, c in ROLE_COLOURS_KML.items()
    )
    lines = []
    for role, line, its in _runs(plan):
        coords = " ".join(f"{i.lon:.8f},{i.lat:.8f},0" for i in its)
        name = f"{role} {line}" if line is not None else role
        lines.append(f"<Placemark><name>{escape(name)}</name><styleUrl>#{role}</styleUrl>"
                     f"<LineString><tessellate>1</tessellate><coordinates>{coords}</coordinates></LineString></Placemark>")
    marks = [f"<Placemark><name>{escape(name)}</name><Point><coordinates>{lon:.8f},{lat:.8f},0</coordinates></Point></Placemark>"
             for _role, name, lon, lat in _markers(plan)]
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2"><Document>'
            f"<name>Riverine {escape(plan.pattern)} plan</name>{styles}"
            f"<Folder><name>lines</name>{''.join(lines)}</Folder>"
            f"<Folder><name>markers</name>{''.join(marks)}</Folder></Document></kml>\n")


def export_files(plan: Plan, path: str | Path) -> list[tuple[Path, bytes]]:
    """Every file the export to ``path`` writes: GeoJSON adds its markers file beside it."""
    blobs = [(Path(path), export_bytes(plan, path))]
    if Path(path).suffix.lower() in (".geojson", ".json"):
        blobs.append((markers_path(path), markers_geojson(plan).encode()))
    return blobs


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
