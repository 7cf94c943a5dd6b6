"""Load a plan file and decide whether it may be flown.

Validation follows ``docs/contracts.md`` and happens entirely before anything is
sent to the vehicle: a plan that fails here leaves the autopilot untouched. Every
message names the file, the field and the offending value.

Checks, in order: JSON and the QGroundControl envelope (fileType, versions,
firmware and vehicle type), the ``riverine`` block (format version, one role per
item, lines consistent with the items; a plan without one has each leg taken as
a survey line, ``missions.planfile.bare_riverine_block``, and a warning), each item (command 16, frame 3, finite
coordinates), the item count against the autopilot's limit, every item inside the
geofence (inclusion ring minus islands), and every leg between consecutive items
inside the water.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Point, Polygon

from missions.geo import LocalProjection
from missions.planfile import Leg, bare_riverine_block, is_inclusion, split_legs
from onboard.executor.errors import PlanRejected

SUPPORTED_FORMAT_VERSIONS = (1,)
MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_SURFACE_BOAT = 11
ROLES = ("survey", "turn", "transit")

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PlanItem:
    """One waypoint of the plan; ``index`` into ``mission.items``, uploaded at ``seq``."""

    index: int
    lat: float
    lon: float
    role: str
    line: int | None

    @property
    def seq(self) -> int:
        return self.index + 1


@dataclass(frozen=True, slots=True)
class SurveyLine:
    """A survey line: the boat is on it from ``first_item`` to ``last_item`` (item indices)."""

    id: int
    first_item: int
    last_item: int
    length_m: float


@dataclass(frozen=True)
class Plan:
    """A validated plan, with the geometry the executor needs for progress and resume."""

    source: str
    sha256: str
    text: str
    items: tuple[PlanItem, ...]
    lines: tuple[SurveyLine, ...]
    home_latlon: tuple[float, float]
    cruise_speed_mps: float
    fence_inclusions: tuple[tuple[tuple[float, float], ...], ...]
    """Inclusion rings, ``(lat, lon)``; the first is the water's outer ring."""
    fence_exclusions: tuple[tuple[tuple[float, float], ...], ...]
    projection: LocalProjection
    xy: FloatArray
    """Item positions in local metres, shape (n, 2)."""
    cum_m: FloatArray
    """Path length from item 0 to item k, shape (n,)."""
    warnings: tuple[str, ...] = ()
    """What was assumed to read it (a plan without its ``riverine`` block)."""
    legs: tuple[Leg, ...] = ()
    """The missions flown one after the other (one when the plan fits the autopilot)."""

    @property
    def total_length_m(self) -> float:
        return float(self.cum_m[-1])

    def line_of_item(self, index: int) -> SurveyLine | None:
        """The survey line whose leg ends at item ``index`` (``None`` for turns/transits)."""
        line_id = self.items[index].line
        if line_id is None:
            return None
        # By range, not only by id: a line id may label more than one run of legs.
        for line in self.lines:
            if line.id == line_id and line.first_item < index <= line.last_item:
                return line
        for line in self.lines:
            if line.id == line_id:
                return line
        return None


def plan_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def load_plan(
    path: str | Path, *, max_items: int = 724, water_tolerance_m: float = 0.5
) -> Plan:
    """Read and validate a plan file. Raises :class:`PlanRejected` (exit code 2).

    Parameters
    ----------
    max_items
        The most mission items the autopilot stores, home (seq 0) included.
    water_tolerance_m
        How far a leg may stray outside the water polygon (rounding of coordinates
        to 1e-7 degrees moves points by ~1 cm).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise PlanRejected(f"{p}: cannot read plan file: {err.strerror}") from err
    except UnicodeDecodeError as err:
        raise PlanRejected(f"{p}: not UTF-8 text at byte {err.start}") from err
    return parse_plan(text, source=str(p), max_items=max_items, water_tolerance_m=water_tolerance_m)


def parse_plan(
    text: str, *, source: str = "<plan>", max_items: int = 724, water_tolerance_m: float = 0.5
) -> Plan:
    """Validate plan text; see :func:`load_plan`."""
    v = _Validator(source)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise PlanRejected(
            f"{source}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
        ) from err
    v.expect_obj(doc, "")
    v.expect_equal(doc, "fileType", "Plan")
    mission = v.get_obj(doc, "mission")
    v.expect_equal(mission, "version", 2, "mission.")
    v.expect_equal(mission, "firmwareType", MAV_AUTOPILOT_ARDUPILOTMEGA, "mission.")
    v.expect_equal(mission, "vehicleType", MAV_TYPE_SURFACE_BOAT, "mission.")
    warnings: tuple[str, ...] = ()
    if "riverine" in doc:
        riverine = v.get_obj(doc, "riverine")
    else:  # re-saved by QGroundControl, or from another planner: each leg a line
        riverine, warning = bare_riverine_block(mission.get("items"), source)
        warnings = (warning,)
    fmt = riverine.get("format_version")
    if fmt not in SUPPORTED_FORMAT_VERSIONS:
        v.fail(
            "riverine.format_version",
            f"expected one of {list(SUPPORTED_FORMAT_VERSIONS)}, got {fmt!r}",
        )

    raw_items = mission.get("items")
    if not isinstance(raw_items, list) or not raw_items:
        v.fail("mission.items", f"expected a non-empty list, got {_short(raw_items)}")
    n = len(raw_items)
    if max_items < 2:  # home occupies seq 0 on ArduPilot: nothing to fly in a leg
        v.fail("mission.items", f"the autopilot's limit of {max_items} items (config "
               "executor.max_mission_items) leaves no room beside home")
    roles = riverine.get("items")
    if not isinstance(roles, list) or len(roles) != n:
        got = len(roles) if isinstance(roles, list) else _short(roles)
        v.fail("riverine.items", f"expected {n} entries (one per mission item), got {got}")

    items: list[PlanItem] = []
    for k, (raw, meta) in enumerate(zip(raw_items, roles, strict=True)):
        items.append(v.item(k, raw, meta))

    lines = v.lines(riverine.get("lines"), items)

    cruise = mission.get("cruiseSpeed", 2.0)
    if not _is_number(cruise) or not 0.0 < float(cruise) < 20.0:
        v.fail("mission.cruiseSpeed", f"expected a speed in (0, 20) m/s, got {cruise!r}")

    home_raw = mission.get("plannedHomePosition")
    if home_raw is None:
        home = (items[0].lat, items[0].lon)
    else:
        if (
            not isinstance(home_raw, list)
            or len(home_raw) < 2
            or not all(_is_number(c) for c in home_raw[:2])
        ):
            v.fail("mission.plannedHomePosition", f"expected [lat, lon, alt], got {_short(home_raw)}")
        home = (float(home_raw[0]), float(home_raw[1]))
        v.latlon("mission.plannedHomePosition", home[0], home[1])

    inclusions, exclusions = v.fence(doc.get("geoFence"))

    lons = [lon for r in inclusions for _, lon in r]
    lats = [lat for r in inclusions for lat, _ in r]
    proj = LocalProjection((min(lons) + max(lons)) / 2.0, (min(lats) + max(lats)) / 2.0)
    water = _water_polygon(proj, inclusions, exclusions, v)

    ix, iy = proj.to_local([it.lon for it in items], [it.lat for it in items])
    xy = np.column_stack([ix, iy])
    inside = water.buffer(water_tolerance_m)
    for it, (x, y) in zip(items, xy, strict=True):
        if not inside.covers(Point(x, y)):
            where = _where(water, x, y)
            v.fail(
                f"mission.items[{it.index}]",
                f"waypoint ({it.lat:.7f}, {it.lon:.7f}) is outside the geofence ({where})",
            )
    for k in range(1, n):
        leg = LineString([xy[k - 1], xy[k]])
        if not inside.covers(leg):
            outside = leg.difference(inside).length
            v.fail(
                f"mission.items[{k}]",
                f"leg from item {k - 1} to item {k} leaves the water for {outside:.1f} m",
            )

    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return Plan(
        source=source,
        sha256=plan_sha256(text),
        text=text,
        items=tuple(items),
        lines=tuple(lines),
        home_latlon=home,
        cruise_speed_mps=float(cruise),
        fence_inclusions=tuple(tuple(r) for r in inclusions),
        fence_exclusions=tuple(tuple(r) for r in exclusions),
        projection=proj,
        xy=xy,
        cum_m=cum,
        warnings=warnings,
        legs=_legs(riverine.get("legs"), n, lines, max_items),
    )


def _legs(raw: Any, n: int, lines: Sequence[SurveyLine], capacity: int) -> tuple[Leg, ...]:
    """The plan file's legs when they fit this autopilot, else the plan split for it.

    A plan made for a bigger autopilot (or written before legs existed) is split
    here the same way the planner splits (:func:`missions.planfile.split_legs`).
    """
    if isinstance(raw, list) and raw:
        legs: list[Leg] = []
        nxt = 0
        for lg in raw:
            a = lg.get("first_item") if isinstance(lg, dict) else None
            b = lg.get("last_item") if isinstance(lg, dict) else None
            if not isinstance(a, int) or not isinstance(b, int) or a != nxt or not a <= b < n \
                    or b - a + 1 > capacity - 1:
                break
            legs.append(Leg(a, b, str(lg.get("ends_at", "line_end"))))
            nxt = b + 1
        else:
            if nxt == n:
                return tuple(legs)
    return split_legs(range(n), lines, capacity)


def _water_polygon(
    proj: LocalProjection,
    inclusions: Sequence[Sequence[tuple[float, float]]],
    exclusions: Sequence[Sequence[tuple[float, float]]],
    v: _Validator,
) -> Any:
    """Inside any inclusion polygon and outside every exclusion (QGroundControl's meaning)."""

    def ring(r: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
        x, y = proj.to_local([lon for _, lon in r], [lat for lat, _ in r])
        return list(zip(x.tolist(), y.tolist(), strict=True))

    water: Any = None
    for k, r in enumerate(inclusions):
        outer = Polygon(ring(r))
        if not outer.is_valid:
            v.fail(f"geoFence.polygons (inclusion {k})", "inclusion polygon is not a valid (simple) ring")
        water = outer if water is None else water.union(outer)
    for k, r in enumerate(exclusions):
        hole = Polygon(ring(r))
        if not hole.is_valid:
            v.fail(f"geoFence.polygons (exclusion {k})", "exclusion polygon is not a valid ring")
        water = water.difference(hole)
    return water


def _where(water: Any, x: float, y: float) -> str:
    return f"{water.boundary.distance(Point(x, y)):.1f} m from the water's edge"


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _short(x: object) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


class _Validator:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, message: str) -> NoReturn:
        raise PlanRejected(f"{self.source}: {field}: {message}")

    def expect_obj(self, x: object, field: str) -> None:
        if not isinstance(x, dict):
            self.fail(field or "(top level)", f"expected a JSON object, got {_short(x)}")

    def get_obj(self, parent: dict[str, Any], key: str, prefix: str = "") -> dict[str, Any]:
        x = parent.get(key)
        if not isinstance(x, dict):
            self.fail(prefix + key, f"expected a JSON object, got {_short(x)}")
        return x

    def expect_equal(self, obj: dict[str, Any], key: str, want: object, prefix: str = "") -> None:
        got = obj.get(key)
        if got != want or isinstance(got, bool):
            self.fail(prefix + key, f"expected {want!r}, got {_short(got)}")

    def latlon(self, field: str, lat: float, lon: float) -> None:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat == 0.0 and lon == 0.0):
            self.fail(field, f"expected a WGS84 (lat, lon), got ({lat!r}, {lon!r})")

    def item(self, k: int, raw: object, meta: object) -> PlanItem:
        f = f"mission.items[{k}]"
        if not isinstance(raw, dict):
            self.fail(f, f"expected a JSON object, got {_short(raw)}")
        assert isinstance(raw, dict)
        if raw.get("type") != "SimpleItem":
            self.fail(f + ".type", f"expected 'SimpleItem', got {_short(raw.get('type'))}")
        if raw.get("command") != MAV_CMD_NAV_WAYPOINT:
            self.fail(
                f + ".command",
                f"expected {MAV_CMD_NAV_WAYPOINT} (NAV_WAYPOINT), got {_short(raw.get('command'))}",
            )
        if raw.get("frame") != MAV_FRAME_GLOBAL_RELATIVE_ALT:
            self.fail(f + ".frame", f"expected {MAV_FRAME_GLOBAL_RELATIVE_ALT}, got {_short(raw.get('frame'))}")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            self.fail(f + ".params", f"expected 7 parameters, got {_short(params)}")
        assert isinstance(params, list)
        lat, lon = params[4], params[5]
        if not _is_number(lat) or not _is_number(lon):
            self.fail(f + ".params", f"latitude/longitude must be numbers, got {lat!r}, {lon!r}")
        self.latlon(f + ".params[4:6]", float(lat), float(lon))
        mf = f"riverine.items[{k}]"
        if not isinstance(meta, dict):
            self.fail(mf, f"expected a JSON object, got {_short(meta)}")
        assert isinstance(meta, dict)
        role = meta.get("role")
        if role not in ROLES:
            self.fail(mf + ".role", f"expected one of {list(ROLES)}, got {_short(role)}")
        line = meta.get("line")
        if role == "survey":
            if not isinstance(line, int) or isinstance(line, bool) or line < 0:
                self.fail(mf + ".line", f"a survey leg needs a line id >= 0, got {_short(line)}")
        elif line is not None:
            self.fail(mf + ".line", f"a {role} leg has no line, expected null, got {_short(line)}")
        return PlanItem(k, float(lat), float(lon), str(role), line)

    def lines(self, raw: object, items: Sequence[PlanItem]) -> list[SurveyLine]:
        if not isinstance(raw, list):
            self.fail("riverine.lines", f"expected a list, got {_short(raw)}")
        assert isinstance(raw, list)
        n = len(items)
        out: list[SurveyLine] = []
        for i, entry in enumerate(raw):
            f = f"riverine.lines[{i}]"
            if not isinstance(entry, dict):
                self.fail(f, f"expected a JSON object, got {_short(entry)}")
            assert isinstance(entry, dict)
            lid, a, b = entry.get("id"), entry.get("first_item"), entry.get("last_item")
            if not all(isinstance(x, int) and not isinstance(x, bool) for x in (lid, a, b)):
                self.fail(f, f"id, first_item and last_item must be integers, got {_short(entry)}")
            assert isinstance(lid, int) and isinstance(a, int) and isinstance(b, int)
            if not 0 <= a < b < n:
                self.fail(f, f"expected 0 <= first_item < last_item < {n}, got {a}..{b}")
            bad = [k for k in range(a + 1, b + 1) if items[k].line != lid]
            if bad:
                self.fail(
                    f,
                    f"legs ending at items {a + 1}..{b} must belong to line {lid}; "
                    f"item {bad[0]} has line {items[bad[0]].line!r}",
                )
            length = entry.get("length_m", 0.0)
            out.append(SurveyLine(lid, a, b, float(length) if _is_number(length) else 0.0))
        known = {ln.id for ln in out}
        for it in items:
            if it.line is not None and it.line not in known:
                self.fail(f"riverine.items[{it.index}].line", f"line {it.line} is not in riverine.lines")
        return out

    def fence(
        self, raw: object
    ) -> tuple[list[list[tuple[float, float]]], list[list[tuple[float, float]]]]:
        if not isinstance(raw, dict):
            self.fail("geoFence", f"expected a JSON object with polygons, got {_short(raw)}")
        assert isinstance(raw, dict)
        polys = raw.get("polygons")
        if not isinstance(polys, list):
            self.fail("geoFence.polygons", f"expected a list, got {_short(polys)}")
        assert isinstance(polys, list)
        inclusions: list[list[tuple[float, float]]] = []
        exclusions: list[list[tuple[float, float]]] = []
        for i, poly in enumerate(polys):
            f = f"geoFence.polygons[{i}]"
            if not isinstance(poly, dict):
                self.fail(f, f"expected a JSON object, got {_short(poly)}")
            assert isinstance(poly, dict)
            ring = poly.get("polygon")
            if not isinstance(ring, list) or len(ring) < 3:
                self.fail(f + ".polygon", f"expected at least 3 [lat, lon] vertices, got {_short(ring)}")
            assert isinstance(ring, list)
            pts: list[tuple[float, float]] = []
            for j, pt in enumerate(ring):
                if not isinstance(pt, list) or len(pt) != 2 or not all(_is_number(c) for c in pt):
                    self.fail(f"{f}.polygon[{j}]", f"expected [lat, lon], got {_short(pt)}")
                self.latlon(f"{f}.polygon[{j}]", float(pt[0]), float(pt[1]))
                pts.append((float(pt[0]), float(pt[1])))
            if is_inclusion(poly):
                inclusions.append(pts)
            else:
                exclusions.append(pts)
        if not inclusions:
            self.fail("geoFence.polygons", "no inclusion polygon (the water's outer ring)")
        return inclusions, exclusions
