"""Plan the gaps: re-fly only the missed stretches of the plan's survey lines.

What is missed is each survey line minus the valid swath (so a line flown with
the sonar off comes back whole, a dropout comes back as the stretch it lasted).
Stretches of one line closer than a footprint are joined, each is lengthened by
half a footprint at both ends to overlap what was sounded, and the stretches are
ordered from the start point to minimise transit: exactly (dynamic programming
over subsets and directions) up to ``EXACT_ORDER_MAX`` stretches, greedy nearest
end plus 2-opt beyond. Transits are shortest paths through the water (a
visibility graph on the water polygon shrunk by the plan's margin), so a transit
never cuts across a bend's point bar or an island.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import shapely
import shapely.ops
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import substring

from missions.survey.coverage import CoverageReport, polygons
from missions.survey.errors import SurveyError, SurveyInputError
from missions.survey.plans import SurveyPlan

FloatArray = npt.NDArray[np.float64]
EXACT_ORDER_MAX = 9


@dataclass(frozen=True, slots=True)
class Stretch:
    """A stretch of survey line ``source_line`` to re-fly, as a polyline in UTM metres."""

    source_line: int
    coords: FloatArray

    @property
    def length_m(self) -> float:
        d = np.diff(self.coords, axis=0)
        return float(np.hypot(d[:, 0], d[:, 1]).sum())


@dataclass(slots=True)
class FillRoute:
    """The waypoints of the gap plan, with each leg's role (per docs/contracts.md)."""

    xy: FloatArray  # (n, 2) UTM metres, the mission items in order
    roles: list[str]  # role of the leg that ends at item k
    line_of_item: list[int | None]
    stretches: list[Stretch]  # in flying order (fill line i = stretches[i])
    transit_m: float
    survey_m: float
    start_xy: tuple[float, float]
    return_m: float  # water distance from the end of the route back to the start
    returns: bool  # the route itself ends with that return leg
    unfilled_gap_m2: float = 0.0
    notes: list[str] = field(default_factory=list)


def missed_stretches(report: CoverageReport, *, min_length_m: float | None = None) -> list[Stretch]:
    foot = report.footprint_m
    min_len = foot if min_length_m is None else min_length_m
    out: list[Stretch] = []
    for ln in report.lines:
        if ln.geometry_xy is None or ln.missing_xy is None or ln.missing_xy.is_empty:
            continue
        line = ln.geometry_xy
        parts = [g for g in getattr(ln.missing_xy, "geoms", [ln.missing_xy]) if g.length > 0]
        spans = sorted(
            (min(line.project(Point(p.coords[0])), line.project(Point(p.coords[-1]))),
             max(line.project(Point(p.coords[0])), line.project(Point(p.coords[-1]))))
            for p in parts
        )
        merged: list[list[float]] = []
        for a, b in spans:
            if merged and a - merged[-1][1] < foot:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        for a, b in merged:
            if b - a < min_len:
                continue
            a2, b2 = max(0.0, a - foot / 2), min(line.length, b + foot / 2)
            piece = substring(line, a2, b2)
            out.append(Stretch(ln.id, np.asarray(piece.coords, float)))
    return out


class NothingToFill(SurveyError):
    """Every survey line was sounded: there is no gap plan to write (not an error for the CLI)."""


class WaterRouter:
    """Shortest paths inside a polygon: a visibility graph over its (simplified) vertices."""

    def __init__(self, water: BaseGeometry, margin_m: float) -> None:
        polys = polygons(water)
        if not polys:
            raise SurveyInputError("the plan's water polygon is empty")
        inner = water.buffer(-margin_m) if margin_m > 0 else water
        if inner.is_empty:
            inner = water
        self._free = water.buffer(-margin_m / 2) if margin_m > 0 else water
        if self._free.is_empty:
            self._free = water
        shapely.prepare(self._free)
        # The start and the line ends may sit on the margin itself (a plan's start
        # is often at the bank): their own legs only need to stay on the water.
        self._water = water.buffer(0.5)
        shapely.prepare(self._water)
        simple = inner.simplify(max(margin_m, 1.0) / 2)
        self._nodes = np.unique(np.round(shapely.get_coordinates(simple.boundary), 3), axis=0)

    def snap(self, p: FloatArray) -> FloatArray:
        """``p`` itself if it is on the open water, else the nearest point that is."""
        pt = Point(float(p[0]), float(p[1]))
        if self._free.covers(pt):
            return np.asarray(p, float)
        inner = self._free.buffer(-0.1)
        target = inner if not inner.is_empty else self._free
        q = shapely.ops.nearest_points(target, pt)[0]
        return np.array([q.x, q.y])

    def _visible(self, a: FloatArray, b: FloatArray, loose: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        segs = shapely.linestrings(np.stack([a, b], axis=1))
        ok: npt.NDArray[np.bool_] = shapely.covers(self._free, segs)
        if loose.any():
            ok[loose] |= shapely.covers(self._water, segs[loose])
        return ok

    def distances(self, points: FloatArray) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
        """All-pairs water distances between ``points`` (and predecessors for the paths)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        allp = np.vstack([points, self._nodes])
        n = len(allp)
        i, j = np.triu_indices(n, k=1)
        vis = self._visible(allp[i], allp[j], i < len(points))
        i, j = i[vis], j[vis]
        w = np.hypot(*(allp[i] - allp[j]).T)
        graph = coo_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
        dist, pred = dijkstra(graph, indices=np.arange(len(points)), return_predecessors=True)
        return dist[:, : len(points)], pred, allp

    @staticmethod
    def path(pred: npt.NDArray[np.int64], allp: FloatArray, src: int, dst: int) -> FloatArray:
        seq = [dst]
        while seq[-1] != src:
            p = int(pred[src, seq[-1]])
            if p < 0:
                raise SurveyInputError("no path through the water between two gap lines")
            seq.append(p)
        return allp[seq[::-1]]


def _order(d: FloatArray, n: int) -> list[tuple[int, bool]]:
    """Order and direction of ``n`` stretches from node 0.

    ``d`` is the distance matrix over [start, s0.a, s0.b, s1.a, s1.b, ...]; a
    stretch flown forward enters at ``a`` and leaves at ``b``.
    """

    def ends(k: int, rev: bool) -> tuple[int, int]:
        a, b = 1 + 2 * k, 2 + 2 * k
        return (b, a) if rev else (a, b)

    if n <= EXACT_ORDER_MAX:
        full = (1 << n) - 1
        inf = float("inf")
        # best[mask][k][r]: shortest transit having flown `mask`, ending on stretch k flown in direction r.
        best = np.full((1 << n, n, 2), inf)
        back = np.full((1 << n, n, 2, 2), -1, dtype=np.int64)
        for k in range(n):
            for r in (0, 1):
                best[1 << k, k, r] = d[0, ends(k, bool(r))[0]]
        for mask in range(1, full + 1):
            for k in range(n):
                if not mask >> k & 1:
                    continue
                for r in (0, 1):
                    cur = best[mask, k, r]
                    if cur == inf:
                        continue
                    exit_node = ends(k, bool(r))[1]
                    for k2 in range(n):
                        if mask >> k2 & 1:
                            continue
                        m2 = mask | 1 << k2
                        for r2 in (0, 1):
                            c = cur + d[exit_node, ends(k2, bool(r2))[0]]
                            if c < best[m2, k2, r2]:
                                best[m2, k2, r2] = c
                                back[m2, k2, r2] = (k, r)
        flat = int(np.argmin(best[full]))
        k, r = flat // 2, flat % 2
        seq: list[tuple[int, bool]] = []
        mask = full
        while k >= 0:
            seq.append((int(k), bool(r)))
            pk, pr = back[mask, k, r]
            mask &= ~(1 << int(k))
            k, r = int(pk), int(pr)
        return seq[::-1]
    # Greedy nearest entry, then 2-opt on the sequence (reversing a run flips directions).
    left = set(range(n))
    cur = 0
    seq = []
    while left:
        k, r = min(((k, r) for k in left for r in (False, True)), key=lambda t: d[cur, ends(*t)[0]])
        seq.append((k, r))
        cur = ends(k, r)[1]
        left.remove(k)

    def cost(s: list[tuple[int, bool]]) -> float:
        node, total = 0, 0.0
        for k, r in s:
            a, b = ends(k, r)
            total += d[node, a]
            node = b
        return total

    improved = True
    while improved:
        improved = False
        for i in range(len(seq) - 1):
            for j in range(i + 1, len(seq)):
                cand = seq[:i] + [(k, not r) for k, r in reversed(seq[i : j + 1])] + seq[j + 1 :]
                if cost(cand) < cost(seq) - 1e-6:
                    seq, improved = cand, True
    return seq


def plan_fill(
    report: CoverageReport,
    plan: SurveyPlan,
    *,
    start_xy: tuple[float, float],
    margin_m: float | None = None,
    return_to_start: bool = False,
    min_length_m: float | None = None,
) -> FillRoute:
    stretches = missed_stretches(report, min_length_m=min_length_m)
    if not stretches:
        raise NothingToFill(
            f"{plan.source}: nothing to fill: every survey line was sounded "
            f"(within {report.footprint_m / 2:g} m of valid data)"
        )
    if margin_m is None:
        margin_m = plan.margin_m if plan.margin_m is not None else report.footprint_m / 2
    router = WaterRouter(report.water_xy, margin_m)
    # A start on the bank (or just off the fence) routes from the nearest open water.
    pts = [router.snap(np.asarray(start_xy, float))]
    for s in stretches:
        pts += [s.coords[0], s.coords[-1]]
    points = np.vstack(pts)
    dist, pred, allp = router.distances(points)
    order = _order(dist, len(stretches))
    xy: list[FloatArray] = []
    roles: list[str] = []
    lines: list[int | None] = []
    node = 0
    transit = 0.0
    if np.hypot(*(points[0] - np.asarray(start_xy, float))) > 0.01:
        # First onto the open water, then the route.
        xy.append(points[0])
        roles.append("transit")
        lines.append(None)
        transit += float(np.hypot(*(points[0] - np.asarray(start_xy, float))))
    survey = 0.0
    flown: list[Stretch] = []
    for new_id, (k, rev) in enumerate(order):
        s = stretches[k]
        coords = s.coords[::-1] if rev else s.coords
        entry = 2 + 2 * k if rev else 1 + 2 * k
        leg = router.path(pred, allp, node, entry)
        transit += float(dist[node, entry])
        # Transit waypoints (the leg's interior corners), then the stretch's entry.
        for p in leg[1:-1]:
            xy.append(p)
            roles.append("transit")
            lines.append(None)
        xy.append(coords[0])
        roles.append("transit")
        lines.append(None)
        for p in coords[1:]:
            xy.append(p)
            roles.append("survey")
            lines.append(new_id)
        survey += s.length_m
        flown.append(Stretch(s.source_line, coords))
        node = 1 + 2 * k if rev else 2 + 2 * k
    return_m = float(dist[node, 0])
    if return_to_start:
        leg = router.path(pred, allp, node, 0)
        for p in leg[1:]:
            xy.append(p)
            roles.append("transit")
            lines.append(None)
    fill_swath = shapely.union_all(
        [LineString(s.coords).buffer(report.footprint_m / 2) for s in flown]
    )
    left = report.gaps_xy.difference(fill_swath) if not report.gaps_xy.is_empty else Polygon()
    return FillRoute(
        xy=np.vstack(xy),
        roles=roles,
        line_of_item=lines,
        stretches=flown,
        transit_m=transit,
        survey_m=survey,
        start_xy=(float(start_xy[0]), float(start_xy[1])),
        return_m=return_m,
        returns=return_to_start,
        unfilled_gap_m2=float(left.area),
    )


def route_metrics(route: FillRoute, water: BaseGeometry, footprint_m: float) -> dict[str, float | int]:
    """The plan metrics of docs/contracts.md for the gap plan's path.

    Return path % is the paper's: the distance back to the start after the last
    line over the whole distance (the return included).
    """
    path = np.vstack([np.asarray(route.start_xy)[None, :], route.xy])
    seg = np.diff(path, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 1e-6
    seg, seg_len = seg[keep], seg_len[keep]
    heading = np.degrees(np.arctan2(seg[:, 1], seg[:, 0]))
    turn = np.abs((np.diff(heading) + 180.0) % 360.0 - 180.0)
    total = float(seg_len.sum())
    whole = total if route.returns else total + route.return_m
    swath = LineString(path).buffer(footprint_m / 2).intersection(water)
    return {
        "covered_area_pct": round(100.0 * swath.area / max(water.area, 1e-9), 2),
        "return_path_pct": round(100.0 * route.return_m / max(whole, 1e-9), 2),
        "path_length_m": round(total, 1),
        "survey_length_m": round(route.survey_m, 1),
        "transit_length_m": round(total - route.survey_m, 1),
        "turns_over_30deg": int((turn > 30.0).sum()),
        "total_turning_deg": round(float(turn.sum()), 1),
        "segment_length_mean_m": round(float(seg_len.mean()), 1) if len(seg_len) else 0.0,
        "segment_length_sd_m": round(float(seg_len.std()), 1) if len(seg_len) else 0.0,
        "segment_length_max_m": round(float(seg_len.max()), 1) if len(seg_len) else 0.0,
    }
