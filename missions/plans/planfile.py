"""The plan file (``*.plan``): a QGroundControl plan with a ``"riverine"`` block.

docs/contracts.md is the contract. This module holds the one model of a plan
(:class:`Plan`), its one reader (:func:`read_plan`, :func:`parse_plan`,
:func:`from_json`) and its one writer (:func:`write_plan`, atomic: temp file,
fsync, rename). Every user reads plans here: the planner's tools, ``metrics``,
the survey products, the daemon's mission service and the executor.

Reading checks everything the contract says about the file itself: JSON and the
QGroundControl envelope (fileType, versions, firmware and vehicle type), the
``riverine`` block (format version, pattern, one role per item, lines consistent
with the items; a plan without one has each leg taken as a survey line,
:func:`bare_riverine_block`, and a warning), each item (command 16, frame 3,
finite coordinates), home, cruise speed, the fence's rings, capacity and legs.
Whether a plan may be flown by *this* boat is a separate question over the same
:class:`Plan`: :func:`missions.plans.flyable.flyable_here` (the autopilot's item limit,
every item inside the geofence, every leg inside the water); the single fields'
checks are :mod:`missions.plans.fields`. Every error names the file,
the field and the value (:class:`~missions.errors.PlanFileError`, exit code 2).

The module imports the standard library only (``riverine`` builds its parser
without numpy or shapely); the geometry imports them when first asked for.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterable, Sized
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from drivers.shared.fileio import atomic_write
from drivers.shared.jsontext import load_json
from missions.errors import PlanFileError
from missions.plans.fields import FieldChecks
from missions.plans.fields import check_versions as _check_versions
from missions.plans.fields import is_int as _is_int
from missions.plans.fields import is_number as _is_number
from missions.plans.fields import short as _short

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from missions.river.geo import LocalProjection

    FloatArray = npt.NDArray[np.float64]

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

    source: str = field(default="<plan>", compare=False)
    """Where it was read from (a path or a name): errors and mission events name it."""
    text: str = field(default="", compare=False, repr=False)
    """The text it was read from (``""`` for a plan built in memory): what the boat stores and hashes."""
    legs_in_file: bool = field(default=False, compare=False, repr=False)
    """Whether the file said how to split it (else :attr:`legs` were split here, for :attr:`capacity`)."""

    @property
    def start_lonlat(self) -> tuple[float, float]:
        s = self.parameters["start_lonlat"]
        return float(s[0]), float(s[1])

    @property
    def sha256(self) -> str:
        """The hash of the text read (of :func:`dumps` for a plan built in memory)."""
        return plan_sha256(self.text or dumps(self).decode("utf-8"))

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

    # The geometry (numpy and pyproj, imported when first asked for).

    @cached_property
    def projection(self) -> LocalProjection:
        """A local metric frame centred on the fence's inclusion rings (on the items without a fence)."""
        from missions.river.geo import LocalProjection

        pts = [p for r in self.fence_inclusion for p in r] or [(it.lat, it.lon) for it in self.items]
        pts = pts or [self.home]
        lats, lons = [a for a, _ in pts], [b for _, b in pts]
        return LocalProjection((min(lons) + max(lons)) / 2.0, (min(lats) + max(lats)) / 2.0)

    @cached_property
    def xy(self) -> FloatArray:
        """Item positions in :attr:`projection`'s metres, shape (n, 2)."""
        import numpy as np

        x, y = self.projection.to_local([it.lon for it in self.items], [it.lat for it in self.items])
        return np.column_stack([np.asarray(x, float), np.asarray(y, float)])

    @cached_property
    def cum_m(self) -> FloatArray:
        """Path length from item 0 to item k, shape (n,)."""
        import numpy as np

        xy = self.xy
        return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])))])

    @property
    def total_length_m(self) -> float:
        return float(self.cum_m[-1]) if self.items else 0.0


def plan_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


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


#: Larger plan files are refused before parsing, naming the file.
MAX_PLAN_CHARS = 64 * 2**20
def read_plan(path: str | Path) -> Plan:
    """Read and check a plan file; errors name the file, the field and the value."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise PlanFileError(src, "file", "does not exist") from err
    except UnicodeDecodeError as err:
        raise PlanFileError(src, "file", f"cannot be read (not UTF-8 text at byte {err.start})") from err
    except OSError as err:
        raise PlanFileError(src, "file", f"cannot be read ({err.strerror or err})") from err
    return parse_plan(text, src)


def parse_plan(text: str, source: str = "<plan>") -> Plan:
    """Check plan text (see :func:`read_plan`); the plan keeps the text, for its hash."""
    if len(text) > MAX_PLAN_CHARS:
        raise PlanFileError(source, "file", f"{len(text):,} characters; at most {MAX_PLAN_CHARS:,} for a plan "
                            "file (a plan of 100,000 items is ~25 MB)")
    doc = load_json(text, source, PlanFileError)
    return replace(from_json(doc, source), text=text)


class _Reader(FieldChecks):
    """The checks, each failing with the file, the field and the value."""

    def item(self, k: int, raw: object, meta: object) -> PlanItem:
        f = f"mission.items[{k}]"
        raw = self.obj(raw, f)
        if raw.get("type") != "SimpleItem":
            self.fail(f + ".type", f"expected 'SimpleItem', got {_short(raw.get('type'))}")
        if raw.get("command") != MAV_CMD_NAV_WAYPOINT or isinstance(raw.get("command"), bool):
            self.fail(f + ".command",
                      f"expected {MAV_CMD_NAV_WAYPOINT} (NAV_WAYPOINT), got {_short(raw.get('command'))}")
        if raw.get("frame") != MAV_FRAME_GLOBAL_RELATIVE_ALT or isinstance(raw.get("frame"), bool):
            self.fail(f + ".frame", f"expected {MAV_FRAME_GLOBAL_RELATIVE_ALT}, got {_short(raw.get('frame'))}")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            self.fail(f + ".params", f"expected 7 parameters, got {_short(params)}")
        lat, lon = params[4], params[5]
        if not _is_number(lat) or not _is_number(lon):
            self.fail(f + ".params", f"latitude/longitude must be numbers, got {lat!r}, {lon!r}")
        self.latlon(f + ".params[4:6]", float(lat), float(lon))
        mf = f"riverine.items[{k}]"
        meta = self.obj(meta, mf)
        role = meta.get("role")
        if role not in ROLES:
            self.fail(mf + ".role", f"expected one of {list(ROLES)}, got {_short(role)}")
        line = meta.get("line")
        if role == "survey":
            if not _is_int(line) or line < 0:
                self.fail(mf + ".line", f"a survey leg needs a line id >= 0, got {_short(line)}")
        elif line is not None:
            self.fail(mf + ".line", f"a {role} leg has no line, expected null, got {_short(line)}")
        return PlanItem(float(lat), float(lon), str(role), line)

    def lines(self, raw: object, items: list[PlanItem]) -> tuple[SurveyLine, ...]:
        if not isinstance(raw, list):
            self.fail("riverine.lines", f"expected a list, got {_short(raw)}")
        n = len(items)
        out: list[SurveyLine] = []
        for i, entry in enumerate(raw):
            f = f"riverine.lines[{i}]"
            entry = self.obj(entry, f)
            lid, a, b = entry.get("id"), entry.get("first_item"), entry.get("last_item")
            if not (_is_int(lid) and _is_int(a) and _is_int(b)):
                self.fail(f, f"id, first_item and last_item must be integers, got {_short(entry)}")
            assert isinstance(lid, int) and isinstance(a, int) and isinstance(b, int)
            if not 0 <= a < b < n:
                self.fail(f, f"expected 0 <= first_item < last_item < {n}, got {a}..{b}")
            bad = [k for k in range(a + 1, b + 1) if items[k].line != lid]
            if bad:
                self.fail(f, f"legs ending at items {a + 1}..{b} must belong to line {lid}; "
                             f"item {bad[0]} has line {items[bad[0]].line!r}")
            length = entry.get("length_m", 0.0)
            out.append(SurveyLine(lid, a, b, float(length) if _is_number(length) else 0.0))
        known = {ln.id for ln in out}
        for k, it in enumerate(items):
            if it.line is not None and it.line not in known:
                self.fail(f"riverine.items[{k}].line", f"line {it.line} is not in riverine.lines")
        return tuple(out)

    def fence(self, raw: object) -> tuple[tuple[tuple[LatLon, ...], ...], tuple[tuple[LatLon, ...], ...]]:
        """The inclusion and exclusion rings; a plan without a ``geoFence`` has none (see :func:`missions.plans.flyable.flyable_here`)."""
        if raw is None:
            return (), ()
        polys = self.obj(raw, "geoFence").get("polygons")
        if polys is None:
            return (), ()
        if not isinstance(polys, list):
            self.fail("geoFence.polygons", f"expected a list, got {_short(polys)}")
        inc: list[tuple[LatLon, ...]] = []
        exc: list[tuple[LatLon, ...]] = []
        for i, poly in enumerate(polys):
            f = f"geoFence.polygons[{i}]"
            poly = self.obj(poly, f)
            ring = poly.get("polygon")
            if not isinstance(ring, list) or len(ring) < 3:
                self.fail(f + ".polygon", f"expected at least 3 [lat, lon] vertices, got {_short(ring)}")
            pts: list[LatLon] = []
            for j, pt in enumerate(ring):
                if not isinstance(pt, list) or len(pt) != 2 or not all(_is_number(c) for c in pt):
                    self.fail(f"{f}.polygon[{j}]", f"expected [lat, lon], got {_short(pt)}")
                self.latlon(f"{f}.polygon[{j}]", float(pt[0]), float(pt[1]))
                pts.append((float(pt[0]), float(pt[1])))
            (inc if is_inclusion(poly) else exc).append(tuple(pts))
        return tuple(inc), tuple(exc)

    def legs(self, raw: Any, n: int, capacity: int) -> tuple[Leg, ...]:
        """The plan's legs; a plan written before legs existed gets them split by :class:`Plan`."""
        if raw is None:
            return ()
        if not isinstance(raw, list) or not raw:
            self.fail("riverine.legs", f"expected a non-empty list, got {_short(raw)}")
        out: list[Leg] = []
        nxt = 0
        for i, lg in enumerate(raw):
            where = f"riverine.legs[{i}]"
            lg = self.obj(lg, where)
            a, b, ends_at = lg.get("first_item"), lg.get("last_item"), lg.get("ends_at", "line_end")
            if not _is_int(a) or a != nxt:
                self.fail(f"{where}.first_item", f"expected {nxt} (legs follow each other), got {a!r}")
            if not _is_int(b) or not a <= b < n:
                self.fail(f"{where}.last_item", f"expected {a}..{n - 1}, got {b!r}")
            if b - a + 1 > capacity - 1:
                self.fail(where, f"{b - a + 1} items do not fit capacity {capacity} (home included)")
            if ends_at not in ("line_end", "mid_line", "plan_end"):
                self.fail(f"{where}.ends_at", f"expected line_end, mid_line or plan_end, got {ends_at!r}")
            out.append(Leg(a, b, str(ends_at)))
            nxt = b + 1
        if nxt != n:
            self.fail("riverine.legs", f"the legs end at item {nxt - 1}, the plan at {n - 1}")
        return tuple(out)


def from_json(doc: Any, src: str = "<plan>") -> Plan:
    """Check a parsed plan file (see the module's docstring for the checks, in order)."""
    r = _Reader(src)
    doc = r.obj(doc, "(top level)")
    r.equal(doc, "fileType", "Plan")
    _check_versions(doc, src)
    mission = r.obj(doc.get("mission"), "mission")
    r.equal(mission, "version", 2, "mission.")
    r.equal(mission, "firmwareType", FIRMWARE_ARDUPILOT, "mission.")
    r.equal(mission, "vehicleType", VEHICLE_SURFACE_BOAT, "mission.")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list) or not raw_items:
        r.fail("mission.items", f"expected a non-empty list, got {_short(raw_items)}")
    n = len(raw_items)
    warnings: tuple[str, ...] = ()
    if "riverine" in doc:
        rv = r.obj(doc["riverine"], "riverine")
    else:  # re-saved by QGroundControl, or from another planner: each leg a line
        rv, warning = bare_riverine_block(raw_items, src)
        warnings = (warning,)
    ver = rv.get("format_version")
    if ver != FORMAT_VERSION or isinstance(ver, bool):
        r.fail("riverine.format_version", f"expected {FORMAT_VERSION}, got {_short(ver)}")
    pattern = rv.get("pattern")
    if pattern not in (*PATTERNS, PATTERN_UNKNOWN):
        r.fail("riverine.pattern", f"expected one of {list(PATTERNS)}, got {_short(pattern)}")
    roles = rv.get("items")
    if not isinstance(roles, list) or len(roles) != n:
        got = len(roles) if isinstance(roles, list) else _short(roles)
        r.fail("riverine.items", f"expected {n} entries (one per mission item), got {got}")
    items = [r.item(k, it, rl) for k, (it, rl) in enumerate(zip(raw_items, roles, strict=True))]
    lines = r.lines(rv.get("lines"), items)
    cruise = mission.get("cruiseSpeed", 2.0)
    if not _is_number(cruise) or not 0.0 < float(cruise) < 20.0:
        r.fail("mission.cruiseSpeed", f"expected a speed in (0, 20) m/s, got {cruise!r}")
    home_raw = mission.get("plannedHomePosition")
    if home_raw is None:
        home = (items[0].lat, items[0].lon)
    else:
        if not isinstance(home_raw, list) or len(home_raw) < 2 or not all(_is_number(c) for c in home_raw[:2]):
            r.fail("mission.plannedHomePosition", f"expected [lat, lon, alt], got {_short(home_raw)}")
        home = (float(home_raw[0]), float(home_raw[1]))
        r.latlon("mission.plannedHomePosition", home[0], home[1])
    params_rv = r.obj(rv.get("parameters"), "riverine.parameters")
    start = params_rv.get("start_lonlat")
    if not isinstance(start, list) or len(start) != 2 or not all(_is_number(c) for c in start):
        r.fail("riverine.parameters.start_lonlat", f"expected [lon, lat], got {_short(start)}")
    r.latlon("riverine.parameters.start_lonlat", float(start[1]), float(start[0]))
    r.parameters(params_rv)
    inc, exc = r.fence(doc.get("geoFence"))
    capacity = rv.get("capacity", DEFAULT_CAPACITY)
    if not _is_int(capacity) or capacity < 2:
        r.fail("riverine.capacity", f"expected an integer >= 2, got {_short(capacity)}")
    legs = r.legs(rv.get("legs"), n, capacity)
    return Plan(
        items=tuple(items), pattern=str(pattern), parameters=params_rv,
        map=r.obj(rv.get("map") or {}, "riverine.map"), metrics=r.metrics(rv.get("metrics") or {}),
        fence_inclusion=inc, fence_exclusion=exc, home=home, cruise_speed_mps=float(cruise),
        software=str(rv.get("software", "")), created_utc=str(rv.get("created_utc", "")),
        lines=lines, warnings=warnings, legs=legs, capacity=capacity, source=src, legs_in_file=bool(legs),
    )
