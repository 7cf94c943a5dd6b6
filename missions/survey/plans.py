"""What the post-survey products need from a plan file (docs/contracts.md).

The water polygon (geofence), the waypoints with their roles, the survey lines and
the footprint the plan was made for, in WGS84 and in a local metric frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Polygon
from shapely.geometry.base import BaseGeometry

from missions.geo import LocalProjection
from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PlanLine:
    """Survey line ``id``: waypoints ``first_item..last_item`` (indices into mission.items)."""

    id: int
    first_item: int
    last_item: int


@dataclass(frozen=True, slots=True)
class SurveyPlan:
    source: str
    doc: dict[str, Any]
    water_wgs84: Polygon
    lon: FloatArray
    lat: FloatArray
    roles: tuple[str, ...]
    lines: tuple[PlanLine, ...]
    footprint_m: float | None
    spacing_m: float | None
    start_lonlat: tuple[float, float] | None
    covered_area_pct: float | None

    def line_geometry_wgs84(self, line: PlanLine) -> LineString:
        sl = slice(line.first_item, line.last_item + 1)
        return LineString(np.column_stack([self.lon[sl], self.lat[sl]]))

    def path_wgs84(self) -> LineString:
        return LineString(np.column_stack([self.lon, self.lat]))


def _field(src: str, doc: Any, *keys: str | int) -> Any:
    cur = doc
    path = []
    for key in keys:
        path.append(str(key))
        try:
            cur = cur[key]
        except (KeyError, IndexError, TypeError) as err:
            raise SurveyInputError(f"{src}: field {'.'.join(path)}: missing") from err
    return cur


def parse_plan(text: str, source: str) -> SurveyPlan:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise SurveyInputError(f"{source}: not JSON (line {err.lineno}): {err.msg}") from err
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        got = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
        raise SurveyInputError(f"{source}: field fileType: expected 'Plan', got {got!r}")
    items = _field(source, doc, "mission", "items")
    lon, lat = [], []
    for k, item in enumerate(items):
        params = _field(source, item, "params")
        try:
            lat.append(float(params[4]))
            lon.append(float(params[5]))
        except (IndexError, TypeError, ValueError) as err:
            raise SurveyInputError(
                f"{source}: field mission.items.{k}.params: expected a latitude and longitude "
                f"at 4 and 5, got {params!r}"
            ) from err
    outer: list[Any] | None = None
    holes: list[Any] = []
    for poly in _field(source, doc, "geoFence", "polygons"):
        ring = [(float(p[1]), float(p[0])) for p in _field(source, poly, "polygon")]
        if poly.get("inclusion", True):
            if outer is None:
                outer = ring
        else:
            holes.append(ring)
    if outer is None or len(outer) < 3:
        raise SurveyInputError(f"{source}: field geoFence.polygons: no inclusion polygon (the water)")
    water = Polygon(outer, holes)
    if not water.is_valid:
        water = water.buffer(0)
    rv = doc.get("riverine") or {}
    roles = tuple(str(it.get("role", "survey")) for it in rv.get("items", [])) or tuple(
        "survey" for _ in items
    )
    if len(roles) != len(items):
        raise SurveyInputError(
            f"{source}: field riverine.items: {len(roles)} roles for {len(items)} mission items"
        )
    lines = []
    for i, ln in enumerate(rv.get("lines", [])):
        try:
            pl = PlanLine(int(ln["id"]), int(ln["first_item"]), int(ln["last_item"]))
        except (KeyError, TypeError, ValueError) as err:
            raise SurveyInputError(f"{source}: field riverine.lines.{i}: {err!r}") from err
        if not 0 <= pl.first_item <= pl.last_item < len(items):
            raise SurveyInputError(
                f"{source}: field riverine.lines.{i}: items {pl.first_item}..{pl.last_item} "
                f"outside mission.items (0..{len(items) - 1})"
            )
        lines.append(pl)
    params = rv.get("parameters") or {}
    start = params.get("start_lonlat")
    metrics = rv.get("metrics") or {}
    return SurveyPlan(
        source=source,
        doc=doc,
        water_wgs84=water,
        lon=np.asarray(lon, float),
        lat=np.asarray(lat, float),
        roles=roles,
        lines=tuple(lines),
        footprint_m=_opt_float(params.get("footprint_m")),
        spacing_m=_opt_float(params.get("spacing_m")),
        start_lonlat=(float(start[0]), float(start[1])) if start else None,
        covered_area_pct=_opt_float(metrics.get("covered_area_pct")),
    )


def _opt_float(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def read_plan(path: str | Path) -> SurveyPlan:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise SurveyInputError(f"{p}: cannot read plan: {err.strerror}") from err
    return parse_plan(text, str(p))


def projection_for(geom: BaseGeometry) -> LocalProjection:
    return LocalProjection.around(geom)
