"""The plan file (``*.plan``): a QGroundControl plan with a ``"riverine"`` block.

docs/contracts.md is the contract; this module is its only writer and the
reader that ``onboard`` (executor) and ``missions`` (survey) use. Writing is
atomic (temp file, fsync, rename).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sized
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from missions.errors import PlanFileError
from missions.fileio import atomic_write

FORMAT_VERSION = 1
#: ArduPilot's mission capacity on a PixHawk with FRAM, home (seq 0) included.
DEFAULT_CAPACITY = 724
ROLES = ("survey", "turn", "transit")
PATTERNS = ("lcover", "zcover", "zcover-fixed", "tcover")
#: The pattern of a plan read without a ``riverine`` block (see :func:`bare_riverine_block`).
PATTERN_UNKNOWN = "unknown"
MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
FIRMWARE_ARDUPILOT = 3
VEHICLE_SURFACE_BOAT = 11

LatLon = tuple[float, float]


@dataclass(frozen=True, slots=True)
class PlanItem:
    """One waypoint; ``role``/``line`` describe the leg that ends here."""

    lat: float
    lon: float
    role: str
    line: int | None


@dataclass(frozen=True, slots=True)
class SurveyLine:
    id: int
    first_item: int
    last_item: int
    length_m: float


@dataclass(frozen=True, slots=True)
class Leg:
    """Items ``first_item``..``last_item`` (inclusive), uploaded and flown as one mission.

    ``ends_at`` is ``"line_end"`` when the last item ends a survey line (always, unless
    one line is longer than the capacity: then ``"mid_line"``), ``"plan_end"`` for the
    last leg.
    """

    first_item: int
    last_item: int
    ends_at: str


class _LineEnd(Protocol):
    @property
    def last_item(self) -> int: ...


def split_legs(items: Sized, lines: Iterable[_LineEnd], capacity: int) -> tuple[Leg, ...]:
    """Cut the mission into legs of at most ``capacity − 1`` items (home takes seq 0), each ending at a line end.

    Greedy: each leg runs to the last line end that fits; a single line longer than
    a leg is cut at the last item that fits.
    """
    per = capacity - 1
    if per < 1:
        raise ValueError(f"capacity {capacity}: expected >= 2 (home and one item)")
    n = len(items)
    ends = sorted({ln.last_item for ln in lines})
    legs: list[Leg] = []
    a = 0
    while n - a > per:
        limit = a + per - 1
        fits = [e for e in ends if a <= e <= limit and e < n - 1]
        if fits:
            legs.append(Leg(a, fits[-1], "line_end"))
        else:
            legs.append(Leg(a, limit, "mid_line"))
        a = legs[-1].last_item + 1
    if n:
        legs.append(Leg(a, n - 1, "plan_end"))
    return tuple(legs)


@dataclass(frozen=True)
class Plan:
    """Everything in a plan file. Rings are ``[(lat, lon), ...]``, not closed."""

    items: tuple[PlanItem, ...]
    pattern: str
    parameters: dict[str, Any]
    map: dict[str, Any]
    metrics: dict[str, Any]
    fence_inclusion: tuple[tuple[LatLon, ...], ...]
    fence_exclusion: tuple[tuple[LatLon, ...], ...]
    home: LatLon
    cruise_speed_mps: float = 2.0
    software: str = "riverine 0.1.0"
    created_utc: str = field(default_factory=lambda: datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    lines: tuple[SurveyLine, ...] = ()
    warnings: tuple[str, ...] = ()
    """What the reader assumed (a plan without its ``riverine`` block); never written."""
    #: How the mission is split for an autopilot of ``capacity`` items; one leg when it fits.
    legs: tuple[Leg, ...] = ()
    capacity: int = DEFAULT_CAPACITY

    def __post_init__(self) -> None:
        if not self.legs:  # a plan built (or read) without legs: split it for its capacity
            object.__setattr__(self, "legs", split_legs(self.items, self.lines, self.capacity))

    @property
    def start_lonlat(self) -> tuple[float, float]:
        s = self.parameters["start_lonlat"]
        return float(s[0]), float(s[1])


def survey_lines(items: tuple[PlanItem, ...], lengths_m: list[float]) -> tuple[SurveyLine, ...]:
    """Maximal runs of legs with the same line id; ``lengths_m[k]`` is leg k's length."""
    out: list[SurveyLine] = []
    k = 0
    while k < len(items):
        lid = items[k].line
        if lid is None:
            k += 1
            continue
        j = k
        while j + 1 < len(items) and items[j + 1].line == lid:
            j += 1
        # The leg ending at item k is the line's first leg: the line starts at item k-1.
        first = max(k - 1, 0)
        out.append(SurveyLine(lid, first, j, round(sum(lengths_m[k : j + 1]), 2)))
        k = j + 1
    return tuple(out)


def bare_riverine_block(raw_items: Any, src: str) -> tuple[dict[str, Any], str]:
    """A stand-in ``riverine`` block for a plan without one, and the warning that says so.

    QGroundControl drops keys it does not know when it saves a plan, and other
    planners never wrote one. Such a plan is still a mission: item 0 is reached in
    transit and every leg after it is taken as a survey line of its own. Nothing
    else is known (pattern, footprint, spacing, map provenance); the items keep
    being checked by the reader as usual. Used by every plan reader (this module's,
    ``onboard.executor.plan``'s) so they agree on what a bare plan means.
    """
    items = raw_items if isinstance(raw_items, list) else []
    coords: list[tuple[float, float] | None] = []
    for it in items:
        try:
            lat, lon = float(it["params"][4]), float(it["params"][5])
            coords.append((lat, lon) if math.isfinite(lat) and math.isfinite(lon) else None)
        except (KeyError, IndexError, TypeError, ValueError):
            coords.append(None)
    n = len(items)
    roles: list[dict[str, Any]] = [
        {"role": "transit", "line": None} if k == 0 else {"role": "survey", "line": k - 1} for k in range(n)
    ]
    lines = [
        {"id": k - 1, "first_item": k - 1, "last_item": k, "length_m": _leg_m(coords[k - 1], coords[k])}
        for k in range(1, n)
    ]
    parameters: dict[str, Any] = {}
    if coords and coords[0] is not None:
        parameters["start_lonlat"] = [coords[0][1], coords[0][0]]
    block = {
        "format_version": FORMAT_VERSION, "software": "", "created_utc": "",
        "pattern": PATTERN_UNKNOWN, "parameters": parameters, "map": {},
        "items": roles, "lines": lines, "metrics": {},
    }
    warning = (
        f"{src}: no 'riverine' block (a plan re-saved by QGroundControl or made by another "
        f"planner): each of its {max(n - 1, 0)} legs is taken as a survey line; pattern, "
        "footprint and map provenance are unknown"
    )
    return block, warning


def _leg_m(a: tuple[float, float] | None, b: tuple[float, float] | None) -> float:
    if a is None or b is None:
        return 0.0
    from pyproj import Geod

    return round(float(Geod(ellps="WGS84").inv(a[1], a[0], b[1], b[0])[2]), 2)


def is_inclusion(polygon: dict[str, Any]) -> bool:
    """Whether a ``geoFence`` polygon is water (inclusion) rather than an island (exclusion).

    QGroundControl's reading, the one every reader of plan files uses: a polygon
    without ``inclusion`` is an inclusion polygon.
    """
    return bool(polygon.get("inclusion", True))


def to_json(plan: Plan) -> dict[str, Any]:
    items = []
    for k, it in enumerate(plan.items):
        items.append({
            "type": "SimpleItem", "autoContinue": True, "command": MAV_CMD_NAV_WAYPOINT,
            "doJumpId": k + 1, "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": [0, 0, 0, None, round(it.lat, 8), round(it.lon, 8), 0],
            "Altitude": 0, "AltitudeMode": 1, "AMSLAltAboveTerrain": None,
        })
    polygons = [{"version": 1, "inclusion": True, "polygon": [[round(a, 8), round(b, 8)] for a, b in r]}
                for r in plan.fence_inclusion]
    polygons += [{"version": 1, "inclusion": False, "polygon": [[round(a, 8), round(b, 8)] for a, b in r]}
                 for r in plan.fence_exclusion]
    return {
        "fileType": "Plan", "version": 1, "groundStation": "Riverine",
        "mission": {
            "version": 2, "firmwareType": FIRMWARE_ARDUPILOT, "vehicleType": VEHICLE_SURFACE_BOAT,
            "cruiseSpeed": plan.cruise_speed_mps, "hoverSpeed": plan.cruise_speed_mps,
            "plannedHomePosition": [round(plan.home[0], 8), round(plan.home[1], 8), 0],
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": polygons},
        "rallyPoints": {"version": 2, "points": []},
        "riverine": {
            "format_version": FORMAT_VERSION,
            "software": plan.software,
            "created_utc": plan.created_utc,
            "pattern": plan.pattern,
            "parameters": plan.parameters,
            "map": plan.map,
            "items": [{"role": it.role, "line": it.line} for it in plan.items],
            "lines": [{"id": ln.id, "first_item": ln.first_item, "last_item": ln.last_item,
                       "length_m": ln.length_m} for ln in plan.lines],
            "capacity": plan.capacity,
            "legs": [{"first_item": lg.first_item, "last_item": lg.last_item, "ends_at": lg.ends_at}
                     for lg in plan.legs],
            "metrics": plan.metrics,
        },
    }


def dumps(plan: Plan) -> bytes:
    return (json.dumps(to_json(plan), indent=1, allow_nan=False) + "\n").encode()


def write_plan(path: str | Path, plan: Plan) -> None:
    atomic_write(path, dumps(plan))


def read_plan(path: str | Path) -> Plan:
    """Read and check a plan file; errors name the file, the field and the value."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise PlanFileError(src, "file", "does not exist") from err
    except (OSError, UnicodeDecodeError) as err:
        raise PlanFileError(src, "file", f"cannot be read ({err})") from err
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise PlanFileError(src, f"line {err.lineno}", f"not JSON: {err.msg}") from err
    return from_json(doc, src)


#: The QGroundControl plan-file format versions this reader knows (absent: accepted).
_QGC_VERSIONS = (("version", 1), ("mission.version", 2), ("geoFence.version", 2))


def _check_versions(doc: dict[str, Any], src: str) -> None:
    """Refuse a file of a format version we do not know, rather than misread it."""
    for dotted, known in _QGC_VERSIONS:
        obj: Any = doc
        *parents, key = dotted.split(".")
        for name in parents:
            obj = obj.get(name) if isinstance(obj, dict) else None
        if isinstance(obj, dict) and key in obj and (obj[key] != known or isinstance(obj[key], bool)):
            raise PlanFileError(src, dotted, f"format version {obj[key]!r} is not known to this "
                                f"Riverine (expected {known})")


def from_json(doc: Any, src: str = "<plan>") -> Plan:
    def need(obj: Any, key: str, where: str, kind: type | tuple[type, ...]) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            raise PlanFileError(src, f"{where}{key}", "missing")
        val = obj[key]
        if not isinstance(val, kind) or isinstance(val, bool) and kind is not bool:
            raise PlanFileError(src, f"{where}{key}", f"expected {getattr(kind, '__name__', kind)}, got {val!r:.60}")
        return val

    if need(doc, "fileType", "", str) != "Plan":
        raise PlanFileError(src, "fileType", f"expected 'Plan', got {doc['fileType']!r}")
    _check_versions(doc, src)
    mission = need(doc, "mission", "", dict)
    raw_items = need(mission, "items", "mission.", list)
    warnings: tuple[str, ...] = ()
    if "riverine" not in doc:
        rv, warning = bare_riverine_block(raw_items, src)
        warnings = (warning,)
    else:
        rv = need(doc, "riverine", "", dict)
    ver = need(rv, "format_version", "riverine.", int)
    if ver != FORMAT_VERSION:
        raise PlanFileError(src, "riverine.format_version", f"expected {FORMAT_VERSION}, got {ver}")
    pattern = need(rv, "pattern", "riverine.", str)
    if pattern not in (*PATTERNS, PATTERN_UNKNOWN):
        raise PlanFileError(src, "riverine.pattern", f"expected one of {PATTERNS}, got {pattern!r}")
    roles = need(rv, "items", "riverine.", list)
    if len(roles) != len(raw_items):
        raise PlanFileError(src, "riverine.items", f"{len(roles)} entries for {len(raw_items)} mission items")
    items: list[PlanItem] = []
    for k, (it, rl) in enumerate(zip(raw_items, roles, strict=True)):
        where = f"mission.items[{k}]."
        cmd = need(it, "command", where, int)
        if cmd != MAV_CMD_NAV_WAYPOINT:
            raise PlanFileError(src, f"{where}command", f"expected {MAV_CMD_NAV_WAYPOINT}, got {cmd}")
        params = need(it, "params", where, list)
        try:
            lat, lon = float(params[4]), float(params[5])
        except (IndexError, TypeError, ValueError) as err:
            raise PlanFileError(src, f"{where}params", f"no lat, lon in {params!r:.60}") from err
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise PlanFileError(src, f"{where}params", f"({lat}, {lon}) is not a lat, lon")
        role = need(rl, "role", f"riverine.items[{k}].", str)
        if role not in ROLES:
            raise PlanFileError(src, f"riverine.items[{k}].role", f"expected one of {ROLES}, got {role!r}")
        line = rl.get("line") if isinstance(rl, dict) else None
        if line is not None and not isinstance(line, int):
            raise PlanFileError(src, f"riverine.items[{k}].line", f"expected int or null, got {line!r}")
        items.append(PlanItem(lat, lon, role, line))
    params_rv = need(rv, "parameters", "riverine.", dict)
    start = need(params_rv, "start_lonlat", "riverine.parameters.", list)
    if len(start) != 2:
        raise PlanFileError(src, "riverine.parameters.start_lonlat", f"expected [lon, lat], got {start!r}")
    fence = doc.get("geoFence", {}) or {}
    inc: list[tuple[LatLon, ...]] = []
    exc: list[tuple[LatLon, ...]] = []
    for i, poly in enumerate(fence.get("polygons", []) or []):
        ring = tuple((float(a), float(b)) for a, b in need(poly, "polygon", f"geoFence.polygons[{i}].", list))
        (inc if is_inclusion(poly) else exc).append(ring)
    home = mission.get("plannedHomePosition") or ([items[0].lat, items[0].lon, 0] if items else [0, 0, 0])
    lines = tuple(
        SurveyLine(int(ln["id"]), int(ln["first_item"]), int(ln["last_item"]), float(ln["length_m"]))
        for ln in rv.get("lines", []) or []
    )
    capacity = rv.get("capacity", DEFAULT_CAPACITY)
    if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 2:
        raise PlanFileError(src, "riverine.capacity", f"expected an integer >= 2, got {capacity!r:.60}")
    legs = _legs(rv.get("legs"), tuple(items), lines, capacity, src)
    return Plan(
        items=tuple(items), pattern=pattern, parameters=params_rv,
        map=dict(rv.get("map") or {}), metrics=dict(rv.get("metrics") or {}),
        fence_inclusion=tuple(inc), fence_exclusion=tuple(exc),
        home=(float(home[0]), float(home[1])),
        cruise_speed_mps=float(mission.get("cruiseSpeed", 2.0)),
        software=str(rv.get("software", "")), created_utc=str(rv.get("created_utc", "")),
        lines=lines, warnings=warnings, legs=legs, capacity=capacity,
    )


def _legs(raw: Any, items: tuple[PlanItem, ...], lines: tuple[SurveyLine, ...], capacity: int,
          src: str) -> tuple[Leg, ...]:
    """The plan's legs; a plan written before legs existed gets them split here."""
    if raw is None:
        return ()  # Plan splits it
    if not isinstance(raw, list) or not raw:
        raise PlanFileError(src, "riverine.legs", f"expected a non-empty list, got {raw!r:.60}")
    out: list[Leg] = []
    nxt = 0
    for i, lg in enumerate(raw):
        where = f"riverine.legs[{i}]"
        if not isinstance(lg, dict):
            raise PlanFileError(src, where, f"expected an object, got {lg!r:.60}")
        a, b, ends_at = lg.get("first_item"), lg.get("last_item"), lg.get("ends_at", "line_end")
        if not isinstance(a, int) or a != nxt:
            raise PlanFileError(src, f"{where}.first_item", f"expected {nxt} (legs follow each other), got {a!r}")
        if not isinstance(b, int) or not a <= b < len(items):
            raise PlanFileError(src, f"{where}.last_item", f"expected {a}..{len(items) - 1}, got {b!r}")
        if b - a + 1 > capacity - 1:
            raise PlanFileError(src, f"{where}", f"{b - a + 1} items do not fit capacity {capacity} (home included)")
        if ends_at not in ("line_end", "mid_line", "plan_end"):
            raise PlanFileError(src, f"{where}.ends_at", f"expected line_end, mid_line or plan_end, got {ends_at!r}")
        out.append(Leg(a, b, str(ends_at)))
        nxt = b + 1
    if nxt != len(items):
        raise PlanFileError(src, "riverine.legs", f"the legs end at item {nxt - 1}, the plan at {len(items) - 1}")
    return tuple(out)
