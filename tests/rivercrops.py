"""Representative crops of the shared rivers, small enough to plan in a test."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import shapely
from shapely.geometry import Point, Polygon, box, shape

from missions.river.maps import MapProvenance, RiverMap, from_polygon

DATA = Path(__file__).parent / "data" / "rivers"
#: Per river: the crop's centre as a fraction along start → end and its half-size in degrees.
CROPS = {
    "roanoke_river_va": (0.35, 0.012),
    "neckar_heidelberg_de": (0.5, 0.012),
    "rhine_ketsch_mannheim_de": (0.5, 0.010),
    "thames_london_uk": (0.55, 0.012),
    "vistula_warsaw_pl": (0.5, 0.012),
}


@cache
def crop(name: str) -> RiverMap:
    """The largest piece of the river inside a square window, planned from its western end."""
    f = json.loads((DATA / f"{name}.geojson").read_text())["features"][0]
    water = shape(f["geometry"])
    frac, half = CROPS[name]
    s, e = f["properties"]["start_lonlat"], f["properties"]["end_lonlat"]
    c = (s[0] + frac * (e[0] - s[0]), s[1] + frac * (e[1] - s[1]))
    near = water.exterior.interpolate(water.exterior.project(Point(c)))
    win = box(near.x - half, near.y - half * 0.7, near.x + half, near.y + half * 0.7)
    parts = [p for p in shapely.get_parts(water.intersection(win)) if isinstance(p, Polygon)]
    piece = max(parts, key=lambda p: p.area)
    prov = MapProvenance(f"{name}.geojson (crop)", "0" * 64, "polygon", "EPSG:4326", None)
    return from_polygon(piece, prov)


def write_crop(name: str, path: Path) -> Path:
    """:func:`crop` as a GeoJSON map file (with its end points) for ``riverine plan``."""
    m = crop(name)
    path.write_text(json.dumps({"type": "Feature", "properties": {
        "start_lonlat": list(m.start_lonlat), "end_lonlat": list(m.end_lonlat)},
        "geometry": shapely.geometry.mapping(m.water_wgs84)}))
    return path
