"""The one pipeline every pattern runs through.

frame (cross-sections) → strategy (proposed runs) → legaliser (route round land,
thin waypoints) → a :class:`PlannedPath` in local metres with a role per point.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from missions.errors import BadInputError
from missions.planner.base import PATTERNS, Cluster, PatternStrategy, PlanParams
from missions.planner.bounds import bound_m, lane_assignment_s, time_bound_s
from missions.planner.budget import check_budget
from missions.planner.current import Current, CurrentSpec, StillWater, build_current, max_speed_mps
from missions.planner.frame import ReachFrame
from missions.planner.gapfill import GapFill
from missions.planner.lcover import LCover
from missions.planner.routing import Router
from missions.planner.tcover import TANGENT_WIDTHS, TCover
from missions.planner.timebound import lcover_time_lower_s
from missions.planner.timing import BoatModel, TimeEstimate, predict
from missions.planner.zcover import zcover_equal_triangles, zcover_fixed
from missions.river.geo import FloatArray
from missions.river.maps import RiverMap

log = logging.getLogger(__name__)


@dataclass
class PlannedPath:
    """Waypoints in local metres; ``roles[k]``/``lines[k]`` describe the leg ending at k."""

    pts: FloatArray
    roles: list[str]
    lines: list[int | None]
    frame: ReachFrame
    clusters: list[Cluster] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    bound_m: float = 0.0  # the pattern's own lower bound of path length (bounds.py)
    current: Current = field(default_factory=StillWater)
    boat: BoatModel = field(default_factory=BoatModel)
    time: TimeEstimate | None = None  # predicted under the current (timing.py)
    time_bound_s: float = 0.0
    #: L-Cover under a current: the current-blind plan's predicted time; other patterns: the plan as
    #: proposed's, where the plan kept is a ``return`` plan reversed (reversed_path); else 0
    blind_time_s: float = 0.0
    #: L-Cover under a current: the blind plan's lanes (its sections' counts) timed with every
    #: station's crossings sent the best way and alternating, turns left out (bounds.lane_assignment_s)
    lanes_best_s: float = 0.0
    lanes_alternating_s: float = 0.0
    #: L-Cover under a current: the strict lower bound of any L-Cover plan's time on this frame
    #: (timebound.lcover_time_lower_s); else 0
    time_lower_bound_s: float = 0.0

    @property
    def best_ratio(self) -> float | None:
        """The least time / blind time any plan on the blind plan's lanes can reach: the best
        directions' lane time plus what the blind plan spends beyond its alternating lanes
        (turns, transits, gap fill), over the blind plan's time."""
        if not self.blind_time_s or not self.lanes_alternating_s:
            return None
        return (self.lanes_best_s + self.blind_time_s - self.lanes_alternating_s) / self.blind_time_s


def strategy_for(pattern: str, params: PlanParams) -> PatternStrategy:
    if pattern == "lcover":
        return LCover()
    if pattern == "tcover":
        return TCover()
    if pattern == "zcover":
        return zcover_equal_triangles(params)
    if pattern == "zcover-fixed":
        return zcover_fixed(params)
    raise BadInputError("--pattern", "pattern", f"{pattern!r}: expected one of {PATTERNS}")


def plan_path(river: RiverMap, pattern: str, params: PlanParams, *, frame: ReachFrame | None = None) -> PlannedPath:
    """The plan; under a current (``params.current``), L-Cover is planned both current-blind and
    with its lanes ordered for the current (LCover(velocity)), and a ``return`` plan of any pattern
    is also tried flown the other way round (:func:`reversed_path`); the fastest by the time model
    is kept (docs/planner.md, "Planning for time")."""
    blind = _plan_path(river, pattern, params, frame=frame)
    assert blind is not None
    if isinstance(blind.current, StillWater):
        return blind
    if pattern != "lcover":
        return _faster_reversed(blind, params)
    best = blind
    for joins in (True, False):
        aware = _plan_path(river, pattern, params, frame=blind.frame, aware=True, joins=joins, current=blind.current)
        if aware is None:  # every section joined: nothing to reorder, the blind plan's own
            continue
        assert best.time is not None and aware.time is not None
        if aware.time.total_s < best.time.total_s:
            best = aware
    assert blind.time is not None
    best = _faster_reversed(best, params)
    best.blind_time_s = blind.time.total_s
    best.lanes_best_s, best.lanes_alternating_s = lane_assignment_s(blind.frame, params, blind.current, blind.boat,
                                                                    section_passes(blind, params))
    best.time_lower_bound_s = lcover_time_lower_s(blind.frame, params, blind.current, blind.boat)
    return best


def _faster_reversed(path: PlannedPath, params: PlanParams) -> PlannedPath:
    """A ``return`` plan, or the same flown the other way round if that is faster by the time
    model (then with ``blind_time_s`` the plan's as proposed)."""
    if params.end_behaviour != "return":
        return path
    back = reversed_path(path)
    assert back.time is not None and path.time is not None
    if back.time.total_s >= path.time.total_s:
        return path
    back.blind_time_s = path.time.total_s
    return back


def reversed_path(path: PlannedPath) -> PlannedPath:
    """The same waypoints flown the other way round: a ``return`` plan that went down the river
    over its lines and back up the middle goes down the middle first and surveys on the way back
    up (under a current the transit then has the thalweg's current with it, not against it). Every
    leg keeps its role (the leg ending at waypoint k ends at n − 1 − k); lines are numbered in
    the new order. The legal, thinned path is reversed as it is: routing round land and the
    waypoints' tolerances do not depend on the direction."""
    n = len(path.pts)
    pts = path.pts[::-1].copy()
    roles = ["transit"] + [path.roles[n - j] for j in range(1, n)]
    old = [None] + [path.lines[n - j] for j in range(1, n)]
    renumber: dict[int, int] = {}
    lines: list[int | None] = []
    for ln in old:
        if ln is not None and ln not in renumber:
            renumber[ln] = len(renumber)
        lines.append(None if ln is None else renumber[ln])
    return dataclasses.replace(path, pts=pts, roles=roles, lines=lines, time=predict(pts, path.current, path.boat),
                               blind_time_s=0.0)


def section_passes(path: PlannedPath, params: PlanParams) -> np.ndarray:
    """Each station's pass count in the plan's sections (the largest where two overlap; a
    station in none, past a wedge's start, its own)."""
    from missions.planner.lanes import FewestPasses

    sts = path.frame.stations
    u = np.asarray([st.u_m for st in sts], float)
    obj = FewestPasses(params.spacing_m, params.margin_m)
    out = np.asarray([obj.passes(st) for st in sts], int)
    inside = np.zeros(len(sts), bool)
    for cl in path.clusters:
        m = (u >= cl.u0_m - 1e-6) & (u <= cl.u1_m + 1e-6)
        out[m & ~inside] = 0
        inside |= m
    for cl in path.clusters:
        m = (u >= cl.u0_m - 1e-6) & (u <= cl.u1_m + 1e-6)
        out[m] = np.maximum(out[m], cl.passes)
    return out


def _plan_path(river: RiverMap, pattern: str, params: PlanParams, *, frame: ReachFrame | None = None,
               aware: bool = False, joins: bool = True, current: Current | None = None) -> PlannedPath | None:
    src = river.provenance.source
    params.check("parameters")
    strategy = strategy_for(pattern, params)
    if frame is None:  # a frame given was built already: its work is done
        check_budget(river.water_local, pattern, params, strategy, src)
        frame = ReachFrame.build(river.water_local, river.start_local, river.end_local,
                                 margin_m=params.margin_m, step_m=strategy.station_step_m(params), source=src,
                                 resolution_m=river.provenance.resolution_m,
                                 extend_ends=pattern in ("lcover", "tcover"),
                                 tangent_widths=TANGENT_WIDTHS if pattern == "tcover" else None)
    widest = frame.max_water_width_m
    if params.spacing_m > widest:
        raise BadInputError(src, "spacing_m", f"{params.spacing_m:g} m is wider than the river "
                            f"(widest cross-section {widest:.0f} m)")
    if current is None:
        current = reach_current(params, frame, river)
    if aware:
        strategy = LCover(current.at, joins)
    proposal = strategy.propose(frame, params)
    if isinstance(strategy, LCover) and strategy.same_as_blind:
        return None
    router = Router(frame.free, frame.free_check)
    pts: list[FloatArray] = []
    roles: list[str] = []
    lines: list[int | None] = []
    oks = router.legal_runs([run.pts for run in proposal.runs])
    for r, run in enumerate(proposal.runs):
        legal, _ = router.legalise(run.pts, oks[r])
        tol = run.tolerance_m if run.tolerance_m is not None else params.tolerance_m
        if run.role == "turn":
            thin = legal
        elif run.straddle is None:
            thin = router.simplify_on_line(legal, tol)
        elif run.tolerance_m is None:
            thin = router.simplify(legal, tol, run.straddle)
        else:  # a larger tolerance on the line, or the plan's straddling it: the fewer points
            thin = min(router.simplify_on_line(legal, tol), router.simplify(legal, params.tolerance_m, run.straddle),
                       key=len)
        body = thin if r == 0 else thin[1:]
        if r == 0:
            roles.append("transit")
            lines.append(None)
            body = thin[1:]
            pts.append(thin[:1])
        pts.append(body)
        roles.extend([run.role] * len(body))
        lines.extend([run.line] * len(body))
    allpts = np.vstack(pts)
    # Drop zero-length legs (runs that met exactly).
    keep = np.ones(len(allpts), bool)
    keep[1:] = np.any(np.abs(np.diff(allpts, axis=0)) > 1e-6, axis=1)
    allpts = allpts[keep]
    roles = [r for r, k in zip(roles, keep, strict=True) if k]
    lines = [ln for ln, k in zip(lines, keep, strict=True) if k]
    if pattern in ("lcover", "tcover"):
        allpts, roles, lines = GapFill(params.spacing_m, params.footprint).apply(frame, router, allpts, roles, lines)
    warnings = list(river.warnings)
    for what, xy in frame.skipped:
        lon, lat = river.to_lonlat(xy)
        warnings.append(f"{src}: {what} (at {lon:.6f}, {lat:.6f})")
    if router.routed:
        log.info("%s: %d legs routed round land", src, router.routed)
    boat = boat_model(params)
    return PlannedPath(allpts, roles, lines, frame, proposal.clusters, warnings, bound_m(pattern, frame, params),
                       current, boat, predict(allpts, current, boat),
                       time_bound_s(pattern, frame, params, current, boat))


def boat_model(params: PlanParams) -> BoatModel:
    return BoatModel(params.boat_speed_mps, params.wp_speed_mps)


def reach_current(params: PlanParams, frame: ReachFrame, river: RiverMap) -> Current:
    """The current of ``params.current`` on this reach, refused (exit 2) where the boat could
    not stem it."""
    if params.current is None:
        return StillWater()
    current = build_current(CurrentSpec.parse(params.current), frame, river.projection)
    fastest = max_speed_mps(current, frame)
    if fastest >= params.boat_speed_mps:
        raise BadInputError("command line", "--current",
                            f"{params.current}: {fastest:.2f} m/s on this reach is as fast as the boat "
                            f"(--boat-speed {params.boat_speed_mps:g} m/s): it could not make way upstream")
    return current
