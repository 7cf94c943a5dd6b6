"""Several boats on one reach: the reach cut into parts balanced by predicted time
(``riverine plan --boats N`` / ``--boat-speeds``; docs/planner.md, "Several boats").

The single-boat plan is made first: its frame's centreline is the along-channel axis.
The reach is cut by chords of that frame (normal to the centreline, bank to bank) at
along-channel distances u_1 < … < u_{N−1}, first so that each part's share of the
single plan's predicted time is in proportion to its boat's speed. Each part is then
planned on its own water, grown by the seam overlap into its neighbours (the water
between the chords at u_{k−1} − overlap and u_k + overlap), with the chosen pattern and
its boat's speed, and timed by the same time model (``timing.predict``, under the
current when one is given). The cuts are moved and the parts planned again, the time
per metre of each part scaled by what its plan took over what was expected, until the
slowest part is within ``BALANCE`` of the fastest (or ``ROUNDS`` rounds: the best kept).

Each plan's geofence is its part grown by the overlap (and nothing else: the planner's
margin keeps its path inside that), so neither path nor fence enters another part
beyond the overlap. At each seam the boat before it also flies a crossline (bank to bank)
in the middle of the overlap on its neighbour's side, after its own lines: it crosses the
neighbour's lines, so ``survey qc`` over the boats' logs checks one against the other.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon
from shapely.ops import split as split_geometry

from missions.errors import BadInputError
from missions.planner.base import PlanParams
from missions.planner.frame import ReachFrame, nearest_inside
from missions.planner.pipeline import PlannedPath, plan_path
from missions.planner.routing import Router
from missions.river.geo import FloatArray, LonLat
from missions.river.maps import RiverMap, from_polygon

log = logging.getLogger(__name__)

#: Parts are balanced until the slowest takes at most this much longer than the fastest.
BALANCE = 0.04
#: Most rounds of re-cutting and re-planning.
ROUNDS = 8
#: Each round corrects the time per metre by this power of what a part took over what was
#: expected (a part's turns and sections change in steps as its ends move: undamped, the
#: cuts swung back and forth on a Rhine crop).
DAMPING = 0.5
#: Plans at most per seam when the rounds leave the parts apart (bisection of its cut).
BISECT_STEPS = 7
#: Most boats on one reach.
MAX_BOATS = 16
#: The water is cut into pieces by chords at least this far apart along the centreline (m).
PIECE_STEP_M = 5.0
#: A crossline at a seam is laid out at most this long between waypoints (m).
CROSSLINE_STEP_M = 20.0


def min_part_m(params: PlanParams, overlap_m: float, width_m: float) -> float:
    """The shortest part along the centreline: its own lines need room to turn and its
    overlaps must not meet: max(100 m, 4·s, the typical width, 3·overlap). (Twice the width
    kept the demo's 450 m reach's cut within 70 m, where its parts could not be balanced.)"""
    return max(100.0, 4.0 * params.spacing_m, width_m, 3.0 * overlap_m)


@dataclass(frozen=True)
class Fleet:
    """The boats: their speeds through the water (m/s) and launch points (or None)."""

    speeds: tuple[float, ...]
    overlap_m: float = 20.0
    launches: tuple[LonLat | None, ...] = ()
    crosslines_pct: float | None = None  # check lines across each part's own lines too (plan --crosslines)

    def __post_init__(self) -> None:
        if not self.launches:
            object.__setattr__(self, "launches", (None,) * len(self.speeds))

    def check(self, source: str = "command line") -> None:
        n = len(self.speeds)
        if not 1 <= n <= MAX_BOATS:
            raise BadInputError(source, "--boats", f"{n}: expected 1 to {MAX_BOATS} boats")
        for v in self.speeds:
            if not (math.isfinite(v) and 0.1 <= v <= 50.0):
                raise BadInputError(source, "--boat-speeds", f"{v:g}: expected speeds of 0.1 to 50 m/s")
        if not (math.isfinite(self.overlap_m) and 0 <= self.overlap_m <= 10_000):
            raise BadInputError(source, "--seam-overlap", f"{self.overlap_m:g}: expected 0 to 10000 m")
        if len(self.launches) != n:
            raise BadInputError(source, "--launch", f"{len(self.launches)} given for {n} boats: one per boat, "
                                "in boat order")


@dataclass
class BoatPart:
    boat: int  # 1-based
    speed_mps: float
    u0_m: float  # the part along the single plan's centreline
    u1_m: float
    part: shapely.Geometry  # its water without the overlaps, the single map's local metres
    region: Polygon  # part grown by the overlaps (the plan's water and geofence), same frame
    river: RiverMap  # the region as a map of its own
    path: PlannedPath  # in the region map's local frame
    crosslines: list[int] = field(default_factory=list)
    launch_m: float | None = None  # along-channel distance from its launch to its start

    @property
    def time_s(self) -> float:
        return self.path.time.total_s if self.path.time is not None else 0.0

    def pts_in(self, river: RiverMap) -> FloatArray:
        """The path in ``river``'s local frame."""
        lon, lat = self.river.projection.to_wgs84(self.path.pts[:, 0], self.path.pts[:, 1])
        x, y = river.projection.to_local(lon, lat)
        return np.column_stack([x, y])


@dataclass
class FleetPlan:
    river: RiverMap
    single: PlannedPath
    parts: list[BoatPart]
    rounds: int
    overlap_m: float
    warnings: list[str] = field(default_factory=list)

    @property
    def spread(self) -> float:
        """(slowest − fastest) / fastest predicted time."""
        t = [p.time_s for p in self.parts]
        return (max(t) - min(t)) / max(min(t), 1e-9)


def _cut_line(frame: ReachFrame, u: float) -> tuple[MultiLineString, float]:
    """The chord at the station nearest ``u``, bank to bank (islands' water in between)."""
    st = min(frame.stations, key=lambda s: abs(s.u_m - u))
    t0, t1 = st.intervals[0][0], st.intervals[-1][1]
    ext = frame.margin_m + frame.width_m
    c, nrm = np.asarray(st.centre), np.asarray(st.normal)
    lo, hi = t0 - frame.margin_m - 1.0, t1 + frame.margin_m + 1.0
    long = LineString([st.point(t0 - ext), st.point(t1 + ext)])
    segs = []
    for g in shapely.get_parts(long.intersection(frame.water)):
        if not isinstance(g, LineString) or g.length <= 0:
            continue
        a, b = np.asarray(g.coords[0]), np.asarray(g.coords[-1])
        ta, tb = sorted((float((a - c) @ nrm), float((b - c) @ nrm)))
        if ta <= hi and tb >= lo:  # a piece of this chord's own water (not a meander's beyond)
            d = (b - a) / max(float(np.hypot(*(b - a))), 1e-9)
            segs.append(LineString([a - 0.5 * d, b + 0.5 * d]))  # across the bank, so it splits
    return MultiLineString(segs), st.u_m


class Pieces:
    """The water cut by the frame's chords (every station's, at least ``PIECE_STEP_M`` apart),
    each piece placed along the reach where its inner point meets the centreline."""

    def __init__(self, frame: ReachFrame) -> None:
        us = [st.u_m for st in frame.stations]
        picked, last = [], -math.inf
        for u in us[1:-1]:
            if u - last >= PIECE_STEP_M:
                picked.append(u)
                last = u
        cuts = [_cut_line(frame, u)[0] for u in picked]
        cuts = [c for c in cuts if not c.is_empty]
        geoms = (shapely.get_parts(split_geometry(frame.water, shapely.union_all(cuts)))
                 if cuts else [frame.water])
        self.geoms = [g for g in geoms if isinstance(g, Polygon) and g.area > 0]
        self.u = np.asarray(shapely.line_locate_point(
            frame.centreline, [g.representative_point() for g in self.geoms]), float)

    def between(self, lo: float, hi: float) -> shapely.Geometry:
        """The water placed from ``lo`` (included) to ``hi``."""
        sel = (self.u >= lo) & (self.u < hi)
        return shapely.union_all([g for g, k in zip(self.geoms, sel, strict=True) if k])


def _largest(g: shapely.Geometry, near: Point) -> tuple[Polygon, float]:
    parts = [p for p in shapely.get_parts(g) if isinstance(p, Polygon) and not p.is_empty]
    best = min(parts, key=lambda p: (p.distance(near) > 1.0, -p.area))
    return best, float(sum(p.area for p in parts if p is not best))


def _time_curve(frame: ReachFrame, path: PlannedPath) -> tuple[FloatArray, FloatArray]:
    """(u at station edges, predicted seconds of the single plan per station bin)."""
    us = np.asarray([st.u_m for st in frame.stations], float)
    edges = np.concatenate([[us[0] - 1e6], 0.5 * (us[1:] + us[:-1]), [us[-1] + 1e6]])
    assert path.time is not None
    mids = 0.5 * (path.pts[1:] + path.pts[:-1])
    u = shapely.line_locate_point(frame.centreline, shapely.points(mids))
    per = np.histogram(u, bins=edges, weights=path.time.leg_s)[0]
    if path.time.moving_s > 0:
        per *= path.time.total_s / path.time.moving_s
    per = np.maximum(per, 1e-6 * max(float(per.sum()), 1e-9) / len(per))
    return us, per


def _cuts_for(us: FloatArray, per: FloatArray, shares: Sequence[float]) -> list[float]:
    cum = np.concatenate([[0.0], np.cumsum(per)])
    x = np.concatenate([[us[0]], 0.5 * (us[1:] + us[:-1]), [us[-1]]])
    targets = np.cumsum(shares)[:-1] / sum(shares) * cum[-1]
    return [float(np.interp(t, cum, x)) for t in targets]


def plan_fleet(river: RiverMap, pattern: str, params: PlanParams, fleet: Fleet, *,
               single: PlannedPath | None = None,
               progress: Callable[[str], None] | None = None) -> FleetPlan:
    """Split the reach between the fleet's boats and plan each part (see the module)."""
    fleet.check()
    src = river.provenance.source
    say = progress or (lambda _m: None)
    if single is None:
        say("planning the reach for one boat")
        single = plan_path(river, pattern, replace(params, boat_speed_mps=fleet.speeds[0]))
    frame = single.frame
    us_all = [st.u_m for st in frame.stations]
    length = us_all[-1] - us_all[0]
    n = len(fleet.speeds)
    need = min_part_m(params, fleet.overlap_m, frame.width_m)
    if n > 1 and length < n * need:
        most = max(1, int(length // need))
        raise BadInputError(src, "--boats", f"{n}: this reach is {length:.0f} m along its centreline and each "
                            f"part needs at least {need:.0f} m (max(100 m, 4 × spacing, the typical width "
                            f"{frame.width_m:.0f} m, 3 × seam overlap)): at most {most} boat(s)")
    us, per = _time_curve(frame, single)
    base_v = fleet.speeds[0]
    best: list[BoatPart] | None = None
    best_spread = math.inf
    rounds = 0
    warnings: list[str] = []
    cuts = _cuts_for(us, per, fleet.speeds) if n > 1 else []
    pieces = Pieces(frame)
    for rounds in range(1, ROUNDS + 1):
        cuts = _spread_cuts(cuts, us, need)
        say(f"round {rounds}: cuts at {', '.join(f'{c:.0f}' for c in cuts)} m along the reach")
        parts, warn = _plan_parts(river, frame, pattern, params, fleet, cuts, pieces)
        times = [p.time_s for p in parts]
        spread = (max(times) - min(times)) / max(min(times), 1e-9)
        say(f"  predicted {', '.join(f'{t / 3600:.2f}' for t in times)} h (spread {100 * spread:.1f} %)")
        if spread < best_spread:
            best, best_spread, warnings = parts, spread, warn
        if spread <= BALANCE or n == 1:
            break
        # Scale each part's time per metre by what its plan took over what was expected.
        bounds = [us[0] - 1e6, *cuts, us[-1] + 1e6]
        x = np.concatenate([[us[0]], 0.5 * (us[1:] + us[:-1]), [us[-1]]])
        mid = 0.5 * (x[1:] + x[:-1])
        for k, p in enumerate(parts):
            sel = (mid >= bounds[k]) & (mid < bounds[k + 1])
            expected = float(per[sel].sum()) * base_v / p.speed_mps
            if expected > 0:
                per[sel] *= (p.time_s / expected) ** DAMPING
        cuts = _cuts_for(us, per, fleet.speeds)
    assert best is not None
    if best_spread > BALANCE and n > 1:  # a part's time jumps as its cut moves: bisect each seam
        best, best_spread, warnings, extra = _bisect_seams(river, frame, pattern, params, fleet, best, best_spread,
                                                           warnings, pieces, need, say)
        rounds += extra
    return FleetPlan(river, single, best, rounds, fleet.overlap_m, warnings)


def _bisect_seams(river: RiverMap, frame: ReachFrame, pattern: str, params: PlanParams, fleet: Fleet,
                  best: list[BoatPart], best_spread: float, warnings: list[str], pieces: Pieces, need: float,
                  say: Callable[[str], None]) -> tuple[list[BoatPart], float, list[str], int]:
    """Each seam in turn moved by bisection (the others held) until its two parts' times
    meet, BISECT_STEPS plans at most each; the best split found is kept."""
    us = [st.u_m for st in frame.stations]
    rounds = 0
    for k in range(len(best) - 1):
        cuts = [p.u1_m for p in best[:-1]]
        lo = (cuts[k - 1] if k > 0 else us[0]) + need
        hi = (cuts[k + 1] if k + 1 < len(cuts) else us[-1]) - need
        for _ in range(BISECT_STEPS):
            if hi - lo < 1.0:
                break
            cuts[k] = 0.5 * (lo + hi)
            parts, warn = _plan_parts(river, frame, pattern, params, fleet, cuts, pieces)
            rounds += 1
            times = [p.time_s for p in parts]
            spread = (max(times) - min(times)) / max(min(times), 1e-9)
            say(f"seam {k + 1} at {cuts[k]:.0f} m: predicted {', '.join(f'{t / 3600:.2f}' for t in times)} h "
                f"(spread {100 * spread:.1f} %)")
            if spread < best_spread:
                best, best_spread, warnings = parts, spread, warn
            if parts[k].time_s > parts[k + 1].time_s:
                hi = cuts[k]
            else:
                lo = cuts[k]
            if spread <= BALANCE:
                return best, best_spread, warnings, rounds
    return best, best_spread, warnings, rounds


def _spread_cuts(cuts: list[float], us: FloatArray, need: float) -> list[float]:
    """Cuts at least ``need`` apart and from the reach's ends."""
    out = []
    lo = float(us[0]) + need
    for k, c in enumerate(cuts):
        hi = float(us[-1]) - need * (len(cuts) - k)
        c = min(max(c, lo), hi)
        out.append(c)
        lo = c + need
    return out


def _plan_parts(river: RiverMap, frame: ReachFrame, pattern: str, params: PlanParams, fleet: Fleet,
                cuts: list[float], pieces: Pieces | None = None) -> tuple[list[BoatPart], list[str]]:
    us = [st.u_m for st in frame.stations]
    lo_end, hi_end = us[0] - 1e6, us[-1] + 1e6
    bounds = [lo_end, *cuts, hi_end]
    ov = fleet.overlap_m
    pieces = pieces or Pieces(frame)
    parts: list[BoatPart] = []
    warnings: list[str] = []
    for k, speed in enumerate(fleet.speeds):
        u0, u1 = bounds[k], bounds[k + 1]
        first, last = k == 0, k == len(fleet.speeds) - 1
        part = pieces.between(u0, u1)
        a = u0 if first else u0 - ov
        b = u1 if last else u1 + ov
        # Grown by the overlap into its neighbours' water (not across land into another bend).
        grown = shapely.union_all([part, part.buffer(ov, quad_segs=4).intersection(frame.water)]) if ov > 0 else part
        region, lost = _largest(grown, part.representative_point())
        if lost > 100.0:
            warnings.append(f"boat {k + 1}: {lost:.0f} m² of its part's water is not connected to the rest "
                            "of the part and is left out")
        start = river.start_local if first else _centre_at(frame, a + 1.0)
        end = river.end_local if last else _centre_at(frame, b - 1.0)
        start, end = nearest_inside(region, start), nearest_inside(region, end)
        launch = fleet.launches[k]
        launch_m = None
        if launch is not None:
            start, end, launch_m = _from_launch(river, frame, k, launch, start, end, a, b)
        sub = _region_map(river, region, k, start, end)
        path = plan_path(sub, pattern, replace(params, boat_speed_mps=speed))
        own: list[int] = []
        if fleet.crosslines_pct is not None:
            from missions.planner.crosslines import add_crosslines
            from missions.planner.timing import predict

            with_lines, own = add_crosslines(path, fleet.crosslines_pct)
            path = replace(path, pts=with_lines.pts, roles=with_lines.roles, lines=with_lines.lines,
                           time=predict(with_lines.pts, path.current, path.boat))
        # One crossline a seam, flown by the boat upstream of it (it ends there, unless launched
        # from the other end) in its neighbour's overlap: it crosses the neighbour's lines.
        path, ids = _seam_crosslines(path, sub, river, frame, [],
                                     [] if last else [u1 + ov / 2]) if ov > 0 and len(fleet.speeds) > 1 \
            else (path, [])
        parts.append(BoatPart(k + 1, speed, max(u0, us[0]), min(u1, us[-1]), part, region, sub, path,
                              own + ids, launch_m))
    return parts, warnings


def _centre_at(frame: ReachFrame, u: float) -> tuple[float, float]:
    p = frame.centreline.interpolate(u)
    return float(p.x), float(p.y)


def _from_launch(river: RiverMap, frame: ReachFrame, k: int, launch: LonLat, start: tuple[float, float],
                 end: tuple[float, float], a: float, b: float) -> tuple[tuple[float, float], tuple[float, float], float]:
    """The part flown from its end nearer the boat's launch (along the channel), and how far that is."""
    xy = river.to_local(launch)
    off = float(frame.water.distance(Point(xy)))
    if off > 30.0:
        raise BadInputError("command line", "--launch", f"boat {k + 1}: ({launch[0]:.6f}, {launch[1]:.6f}) is "
                            f"{off:.0f} m from the water: its boat could not reach its part")
    ul = float(frame.centreline.project(Point(xy)))
    us = [st.u_m for st in frame.stations]
    ua, ub = max(a, us[0]), min(b, us[-1])
    if abs(ul - ub) < abs(ul - ua):
        start, end = end, start
        return start, end, max(0.0, abs(ul - ub))
    return start, end, max(0.0, abs(ul - ua))


def _region_map(river: RiverMap, region: Polygon, k: int, start: tuple[float, float],
                end: tuple[float, float]) -> RiverMap:
    lon, lat = river.projection.to_wgs84(*np.asarray(region.exterior.coords).T)
    holes = []
    for ring in region.interiors:
        hlon, hlat = river.projection.to_wgs84(*np.asarray(ring.coords).T)
        holes.append(list(zip(hlon, hlat, strict=True)))
    wgs = shapely.make_valid(Polygon(list(zip(lon, lat, strict=True)), holes))
    if not isinstance(wgs, Polygon):
        wgs = max((p for p in shapely.get_parts(wgs) if isinstance(p, Polygon)), key=lambda p: p.area)
    prov = replace(river.provenance, source=f"{river.provenance.source} (boat {k + 1})")
    return from_polygon(wgs, prov, start=river.to_lonlat(start), end=river.to_lonlat(end))


def _seam_crosslines(path: PlannedPath, sub: RiverMap, river: RiverMap, frame: ReachFrame,
                     near: list[float], far: list[float]) -> tuple[PlannedPath, list[int]]:
    """The path with a crossline in each seam's overlap: the seam at the path's start is
    crossed first (and the boat comes back to its start), the one at its end last."""
    if not (near or far):
        return path, []
    own = path.frame
    # The part's own chords, located on the whole reach's centreline.
    centres = np.asarray([st.centre for st in own.stations], float)
    lon, lat = sub.projection.to_wgs84(centres[:, 0], centres[:, 1])
    gx, gy = river.projection.to_local(lon, lat)
    u_own = shapely.line_locate_point(frame.centreline, shapely.points(np.column_stack([gx, gy])))
    u_start = float(frame.centreline.project(Point(_to_global(sub, river, path.pts[0]))))
    u_end = float(frame.centreline.project(Point(_to_global(sub, river, path.pts[-1]))))
    targets = sorted((*near, *far), key=lambda u: abs(u - u_start) - abs(u - u_end))
    router = Router(own.free, own.free_check)
    next_id = max((ln for ln in path.lines if ln is not None), default=-1) + 1
    head: list[tuple[FloatArray, str, int | None]] = [(path.pts[:1], "transit", None)]
    tail: list[tuple[FloatArray, str, int | None]] = []
    ids: list[int] = []
    here_head, here_tail = path.pts[0], path.pts[-1]
    for u in targets:
        st = own.stations[int(np.argmin(np.abs(u_own - u)))]
        if not st.intervals:
            continue
        at_start = abs(u - u_start) < abs(u - u_end)
        here = here_head if at_start else here_tail
        a, b = max(st.intervals, key=lambda iv: iv[1] - iv[0])
        p, q = np.asarray(st.point(a)), np.asarray(st.point(b))
        if np.hypot(*(q - here)) < np.hypot(*(p - here)):
            p, q = q, p
        n_seg = max(1, math.ceil(float(np.hypot(*(q - p))) / CROSSLINE_STEP_M))
        go = [(router.legalise(np.vstack([here, p]))[0][1:], "transit", None),
              (router.legalise(np.linspace(p, q, n_seg + 1))[0][1:], "survey", next_id)]
        if at_start:
            go.append((router.legalise(np.vstack([q, path.pts[0]]))[0][1:], "transit", None))
            head += go
        else:
            tail += go
            here_tail = q
        ids.append(next_id)
        next_id += 1
    runs = [*head, (path.pts[1:], "", None), *tail]
    allpts: FloatArray = np.vstack([r[0] for r in runs])
    roles: list[str] = []
    lines: list[int | None] = []
    for pts, role, line in runs:
        if role:
            roles += [role] * len(pts)
            lines += [line] * len(pts)
        else:
            roles += path.roles[1:]
            lines += path.lines[1:]
    keep = np.ones(len(allpts), bool)
    keep[1:] = np.any(np.abs(np.diff(allpts, axis=0)) > 1e-6, axis=1)
    from missions.planner.timing import predict

    out = replace(path, pts=allpts[keep], roles=[r for r, kk in zip(roles, keep, strict=True) if kk],
                  lines=[ln for ln, kk in zip(lines, keep, strict=True) if kk])
    out.time = predict(out.pts, path.current, path.boat)
    return out, ids


def _to_global(sub: RiverMap, river: RiverMap, xy: FloatArray) -> tuple[float, float]:
    return river.to_local(sub.to_lonlat((float(xy[0]), float(xy[1]))))
