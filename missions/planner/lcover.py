"""L-Cover: passes parallel to the banks, their number set by width clusters.

Cross-sections every Δw are clustered by the number of passes their width
needs at spacing s (the objective :class:`FewestPasses`); clusters shorter than
``min_cluster_m`` merge into the neighbour needing more passes
(:class:`WidthClustering`). In a cluster with n passes the boat runs n passes
back and forth: odd n ends at the cluster's far end, even n returns to its
start and then transits down the middle to the next cluster.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from missions.planner.base import (
    Cluster,
    PlanParams,
    Proposal,
    RunBuilder,
    line_sigma_m,
    middle_points,
    smooth_across,
)
from missions.planner.frame import INSET_M, ReachFrame, Station
from missions.river.geo import FloatArray

SLACK_PASSES = 0.02
#: Inner passes are smoothed over this many spacings (see LCover.propose).
INNER_SIGMA_PER_S = 4.0
#: Smoothed neighbouring passes may drift this much wider than s apart before they
#: are pulled together (a sliver of up to 0.15 s unswept, against a kink in both).
GAP_SLACK = 1.15
#: Beside islands a channel takes a pass from a neighbouring channel (which then crosses the
#: island between them) only when its own would be more than this much wider apart than s,
#: within SHARE_AHEAD_M down the reach (:func:`shares_ahead`). Such a pass is routed round the
#: island's nearer tip (up to km on a long island), and where two channels swap widths along an
#: island passes hopped back and forth: at 1.03, station by station, the Vistula's legaliser added
#: 28.5 km of survey (3.3 % of ideal): 1.241 × ideal, 99.11 % covered, 328°/km. Station by station
#: 1.05: 1.227 at 99.08 % (1.08: 1.222 at 99.02 %; never: 1.217 at 98.57 %); with the look ahead
#: 300 m 1.05: 1.223 at 99.12 % (but 332°/km), 1.08: 1.219 at 99.06 %, 1.12: 1.215 at 99.01 %;
#: 200 m 1.08: 1.217 at 99.07 %, 315°/km (100 / 150 / 500 m: 1.219 / 1.219 / 1.223).
#: The Roanoke 1.458 → 1.456 at 99.34 %, the other rivers unchanged (1.0: Roanoke 1.460).
SHARE_SLACK = 1.08
#: A channel takes the pass it will need this far down (while the chord keeps its channels) before
#: it needs it, nearer the island's tip, and a donor keeps what it will need there: fewer hops back.
SHARE_AHEAD_M = 200.0
#: Transits down the middle: their waypoints may leave the line by the tolerance either way.
EITHER_SIDE = (-1.0, 1.0)


@dataclass(frozen=True)
class FewestPasses:
    """Objective: the fewest passes at spacing s that cover a cross-section's reachable width.

    Each free interval reaches min(margin, s/2) beyond its ends (the footprint's
    half-width past the margin line), so a strip of width W needs
    ceil((W − 2·max(0, margin − s/2)) / s) passes. A width that overshoots a
    whole number of passes by under SLACK_PASSES·s (2 cm per metre of spacing:
    chord noise on bends) does not get an extra pass.
    """

    spacing_m: float
    margin_m: float

    def passes(self, st: Station) -> int:
        reach = st.free_length_m + len(st.intervals) * 2.0 * (INSET_M + min(self.margin_m, self.spacing_m / 2.0))
        return max(1, math.ceil(reach / self.spacing_m - SLACK_PASSES))


@dataclass(frozen=True)
class WidthClustering:
    """Runs of equal pass counts; runs shorter than ``min_length_m`` merge upward."""

    min_length_m: float

    def clusters(self, u: FloatArray, counts: list[int]) -> list[tuple[int, int, int]]:
        runs: list[list[int]] = []  # [i0, i1, n] inclusive station indices
        for i, n in enumerate(counts):
            if runs and runs[-1][2] == n:
                runs[-1][1] = i
            else:
                runs.append([i, i, n])

        def length(r: list[int]) -> float:
            return float(u[r[1]] - u[r[0]])

        while len(runs) > 1:
            k = min(range(len(runs)), key=lambda j: (length(runs[j]), -runs[j][2]))
            if length(runs[k]) >= self.min_length_m:
                break
            left = runs[k - 1] if k > 0 else None
            right = runs[k + 1] if k + 1 < len(runs) else None
            # The neighbour needing more passes absorbs it, with the larger count:
            # coverage first, a few extra metres of passes second.
            nb = max((r for r in (left, right) if r is not None), key=lambda r: r[2])
            nb[2] = max(nb[2], runs[k][2])
            nb[0] = min(nb[0], runs[k][0])
            nb[1] = max(nb[1], runs[k][1])
            del runs[k]
            merged: list[list[int]] = []
            for r in runs:
                if merged and merged[-1][2] == r[2]:
                    merged[-1][1] = r[1]
                else:
                    merged.append(r)
            runs = merged
        return [(r[0], r[1], r[2]) for r in runs]


#: Where two sections meet and the channel is single (no island), their passes are
#: joined instead of turned: the lanes ramp from the wider section's layout to the
#: narrower one's over this many stations on the narrower side (see join_sections).
JOIN_RAMP_STATIONS = 5
#: At most this many pairs of lanes end or start where two sections are joined ...
MAX_JOIN_PAIRS = 3
#: ... or, on a wide river, one pair per this many lanes of the narrower section.
LANES_PER_JOIN_PAIR = 4


def max_join_pairs(lanes: int) -> int:
    """Pairs of lanes that may end or start where sections with ``lanes`` (the narrower) and more join."""
    return max(MAX_JOIN_PAIRS, lanes // LANES_PER_JOIN_PAIR)


#: Turning per km of path (degrees) a plan should stay under: the river's own bends
#: plus the U-turns at section ends (issue 14: ≤ 300°/km).
TURNING_BUDGET_DEG_PER_KM = 300.0
#: ... but fewer U-turns may lengthen the path by at most this fraction: U-turns are
#: at line ends, not on the lines, and time on the water costs more.
MAX_LENGTH_FOR_TURNS = 0.05


#: Waypoints per km a plan should stay under (issue 14: ≤ 15) ...
WAYPOINT_BUDGET_PER_KM = 15.0
#: ... which choose_sections buys with longer sections only when the estimate at the turning's
#: price is within this much of it (beyond, more length buys too few: the Vistula, the Roanoke),
#: and only if they then fit within MAX_LENGTH_FOR_TURNS (else the turning's price stays).
WAYPOINT_REACH_PER_KM = 2.0
#: What the plan has beyond the thinned lanes (lane_estimates): ramps, U-turn corners,
#: legal splits, gap fill, less the straddled fit's savings: measured +0.3…1.0 per km
#: (Neckar, Thames).
WAYPOINT_EXTRA_PER_KM = 0.7
#: The survey lines turn more once their waypoints are placed (straddled, routed round
#: piers) than the lines thinned on the line (Douglas–Peucker) that line_turning estimates
#: from: measured 79 → 94°/km on the Neckar, 136 → 160 on the Thames, 234 → 255 on the Vistula.
LINE_TURNING_SCALE = 1.15


def lane_estimates(layouts: list[Layout], tolerance_m: float) -> tuple[float, float]:
    """Turning (degrees) and waypoints of the sections' survey lanes per km, the lanes thinned
    on the line at their tolerance: the first × LINE_TURNING_SCALE estimates the plan's line
    turning, the second + WAYPOINT_EXTRA_PER_KM its waypoints per km."""
    lanes = [(lay.grid[:, k], lay.tols[k] or tolerance_m) for lay in layouts
             for k, r in enumerate(lay.roles) if r == "survey" and len(lay.grid) > 1]
    if not lanes:
        return 0.0, 0.0
    geoms = [shapely.linestrings(x) for x, _ in lanes]
    turn = length = 0.0
    for g in shapely.simplify(geoms, tolerance_m):  # turning: at the plan's tolerance
        d = np.diff(shapely.get_coordinates(g), axis=0)
        h = np.arctan2(d[:, 1], d[:, 0])
        turn += float(np.degrees(np.abs((np.diff(h) + np.pi) % (2 * np.pi) - np.pi)).sum())
        length += float(np.hypot(d[:, 0], d[:, 1]).sum())
    # Waypoints: at each lane's own tolerance (pass_tolerances).
    points = int(shapely.get_num_points(shapely.simplify(geoms, [t for _, t in lanes])).sum()) - len(geoms)
    km = max(length / 1000.0, 1e-9)
    return LINE_TURNING_SCALE * turn / km, points / km


def snake_uturns(sections: list[tuple[int, int, int]], channels: np.ndarray) -> float:
    """U-turns of the sections joined where :func:`joinable` will join them (|Δ| / 2 there),
    turned at both ends elsewhere ((n − 1) / 2 at each), and at the reach's ends.
    ``channels``: the free intervals of each station (joins need as many all round the boundary)."""
    trav = [n + (n % 2 == 0) for _, _, n in sections]
    w = JOIN_RAMP_STATIONS
    out = (trav[0] - 1) / 2.0 + (trav[-1] - 1) / 2.0
    for k in range(1, len(sections)):
        ta, tb = trav[k - 1], trav[k]
        i0 = sections[k][0]
        rows = min(sections[k - 1][1] - sections[k - 1][0] + 2, sections[k][1] - i0 + 2)
        if abs(ta - tb) <= 2 * max_join_pairs(min(ta, tb)) and min(ta, tb) >= 3 and rows >= 3 * w \
                and len(np.unique(channels[max(0, i0 - w) : i0 + w + 1])) == 1:
            out += abs(ta - tb) / 2.0
        else:
            out += (ta - 1) / 2.0 + (tb - 1) / 2.0
    return out


def choose_sections(u: FloatArray, counts: list[int], params: PlanParams, line_deg_per_km: float,
                    channels: np.ndarray,
                    waypoints_per_km: Callable[[list[tuple[int, int, int]]], float] | None = None,
                    ) -> list[tuple[int, int, int]]:
    """:class:`ShortestSections` with a U-turn price that keeps the turning and waypoints in budget.

    The price of a U-turn is a Lagrange multiplier on the number of turns: it is
    doubled until the lines' own turning (``line_deg_per_km``, :func:`lane_estimates`)
    plus 180° per U-turn of the joined sections (:func:`snake_uturns`) over the path
    stays under TURNING_BUDGET_DEG_PER_KM. Then, if ``waypoints_per_km`` (the sections'
    estimated waypoints per km) is over WAYPOINT_BUDGET_PER_KM by no more than
    WAYPOINT_REACH_PER_KM, it rises by √2 at a time until they fit (fewer sections: fewer
    ramps and U-turns); if they never fit before the path grows by more than
    MAX_LENGTH_FOR_TURNS over the cheapest price's (on a narrow meandering reach long
    sections would each take the largest count in them), the turning's price stays.
    """
    price = 2.0 * params.spacing_m
    chosen: list[tuple[int, int, int]] = []
    base = math.inf
    turning_ok = False
    turning_pick: list[tuple[int, int, int]] | None = None  # where the waypoints' price started
    def traversed(sections: list[tuple[int, int, int]]) -> float:
        trav = np.asarray([n + (n % 2 == 0) for _, _, n in sections], float)
        length = np.asarray([max(u[i1] - u[i0], params.delta_w) for i0, i1, _ in sections])
        return float((trav * length).sum())

    def turns_ok(sections: list[tuple[int, int, int]], total: float) -> bool:
        km = max(total / 1000.0, 1e-9)
        return line_deg_per_km + 180.0 * snake_uturns(sections, channels) / km <= TURNING_BUDGET_DEG_PER_KM

    blocks = 0  # the shortest wide section, in blocks: set at the cheapest price
    for _ in range(16):
        dp = ShortestSections(params.delta_w, price, min_blocks=max(blocks, 1), wide_passes=MIN_SECTION_PASSES)
        sections = off_tips(dp.clusters(u, counts), counts, channels, u, price)
        if not blocks:  # over the turning budget there: no short wide sections
            blocks = 1 if turns_ok(sections, traversed(sections)) else MIN_SECTION_BLOCKS
            if blocks > 1:
                dp = ShortestSections(params.delta_w, price, min_blocks=blocks, wide_passes=MIN_SECTION_PASSES)
                sections = off_tips(dp.clusters(u, counts), counts, channels, u, price)
        total = traversed(sections)
        base = min(base, total)
        if chosen and total > (1.0 + MAX_LENGTH_FOR_TURNS) * base:
            break
        chosen = sections
        if not turning_ok:
            turning_ok = turns_ok(sections, total)
            if not turning_ok:
                price *= 2.0
                continue
        if waypoints_per_km is None:
            break
        wp = waypoints_per_km(sections)
        if wp <= WAYPOINT_BUDGET_PER_KM:
            return sections
        if turning_pick is None:
            turning_pick = sections
            if wp > WAYPOINT_BUDGET_PER_KM + WAYPOINT_REACH_PER_KM:
                break
        price *= math.sqrt(2.0)
    return turning_pick if turning_pick is not None else chosen


#: Where the turning is over budget at the cheapest price, sections of at least
#: MIN_SECTION_PASSES passes (but the reach's first and last) are at least this many 50 m blocks
#: long: long enough to be joined (3·JOIN_RAMP_STATIONS stations) instead of turning every pass
#: at both ends of a short wide spot (Vistula 360 → 338°/km; from 8 passes the Roanoke's path
#: grew, 1.458 → 1.460; applied whatever the turning, the Neckar 2 m grid's grew 1.149 → 1.151).
MIN_SECTION_BLOCKS = 3
MIN_SECTION_PASSES = 12


#: A boundary between sections within the ramp's reach of an island's (a pier's) tip moves
#: this many stations at most, into the narrower section, to where they can be joined.
TIP_SHIFT_STATIONS = 15
#: ... between sections of at least this many passes (narrower ones' joins save a few U-turns,
#: and the lanes that go on further cost more: Roanoke, 3-7 passes, 1.458 → 1.462 × ideal).
TIP_MIN_PASSES = 8


def off_tips(sections: list[tuple[int, int, int]], counts: list[int], channels: np.ndarray, u: FloatArray,
             uturn_m: float) -> list[tuple[int, int, int]]:
    """Sections whose boundaries are moved off the islands' tips where they can be: up to
    TIP_SHIFT_STATIONS into the narrower section (the wider one's lanes cover its stations), to
    the first station with the same channels all round the ramp (:func:`joinable`), both
    sections staying at least 3·JOIN_RAMP_STATIONS long and of TIP_MIN_PASSES passes, and only if
    the lanes that go on further cost less than the U-turns a join saves (min(lanes) − 1, at
    ``uturn_m`` each)."""
    w = JOIN_RAMP_STATIONS
    c = np.asarray(channels)
    n_st = len(c)

    def clean(i: int) -> bool:
        win = c[max(0, i - w) : i + w + 1]
        return bool(win.min() == win.max())

    out = [list(x) for x in sections]
    for k in range(1, len(out)):
        i0 = out[k][0]
        if clean(i0) or out[k - 1][2] == out[k][2] or min(out[k - 1][2], out[k][2]) < TIP_MIN_PASSES:
            continue
        step = 1 if out[k - 1][2] > out[k][2] else -1  # the wider section takes the stations
        ta, tb = (n + (n % 2 == 0) for n in (out[k - 1][2], out[k][2]))
        for d in range(1, TIP_SHIFT_STATIONS + 1):
            j = i0 + step * d
            if j - out[k - 1][0] < 3 * w or out[k][1] - j + 1 < 3 * w or not 0 < j < n_st or \
                    abs(u[j] - u[i0]) * abs(ta - tb) > uturn_m * (min(ta, tb) - 1):
                break
            if clean(j):
                out[k - 1][1], out[k][0] = j - 1, j
                break
    return [(a, b, n) for a, b, n in out]


@dataclass(frozen=True)
class ShortestSections:
    """Objective: sections of the reach with a pass count each, for the shortest path.

    Every cross-section needs ``counts[i]`` passes; a section with n passes costs
    n traversals if n is odd and n + 1 if even (n passes back to its start, then a
    transit down the middle: every cross-section is crossed an odd number of times
    on the way from v_s to the far end), times its length, plus ``uturn_m`` per
    turn at its ends. Exact dynamic programming over section boundaries every
    ~50 m: where the river widens or narrows for long enough, passes start or end
    there; a short wide spot is covered by its neighbours' count instead of costing
    two more turns. This replaces whole-cluster rounding (WidthClustering), which
    gave every short cluster the larger neighbour's count. Sections of at least
    ``wide_passes`` passes, but the first and the last, are at least ``min_blocks``
    blocks long.
    """

    delta_w_m: float
    uturn_m: float
    block_m: float = 50.0
    lookback_m: float = 8000.0
    min_blocks: int = 1
    wide_passes: int = 12

    def clusters(self, u: FloatArray, counts: list[int]) -> list[tuple[int, int, int]]:
        n_st = len(counts)
        per = max(1, int(round(self.block_m / self.delta_w_m)))
        starts = np.arange(0, n_st, per)
        need = np.maximum.reduceat(np.asarray(counts, int), starts)
        ends = np.append(starts[1:], n_st) - 1
        # Section length: from the first station's u to the next block's first station.
        edge = np.append(u[starts], u[-1] + (u[-1] - u[ends[-1] - 1] if n_st > 1 else self.delta_w_m))
        nb = len(starts)
        back = max(1, int(self.lookback_m / self.block_m))
        best = np.full(nb + 1, np.inf)
        best[0] = 0.0
        arg = np.zeros(nb + 1, int)
        for j in range(1, nb + 1):
            i0 = max(0, j - back)
            n = np.maximum.accumulate(need[i0:j][::-1])[::-1]  # max need of blocks i..j-1
            trav = n + (n % 2 == 0)
            cost = best[i0:j] + trav * (edge[j] - edge[i0:j]) + self.uturn_m * trav
            if self.min_blocks > 1 and j < nb:  # wide sections but the first and last: min_blocks long
                short = np.arange(i0, j) > j - self.min_blocks
                short &= (np.arange(i0, j) > 0) & (n >= self.wide_passes)
                cost = np.where(short, np.inf, cost)
            k = int(np.argmin(cost))
            best[j], arg[j] = cost[k], i0 + k
        out: list[tuple[int, int, int]] = []
        j = nb
        while j > 0:
            i = int(arg[j])
            out.append((int(starts[i]), int(ends[j - 1]), int(need[i:j].max())))
            j = i
        return out[::-1]


#: A groyne pocket (water between a groyne and the bank that the chord cuts off for a few stations):
#: an edge interval at most POCKET_WIDTH_S spacings wide on every station of a split of at most
#: POCKET_STATIONS stations, the land beside it the bank's. The passes go straight past the groyne's
#: tip instead of into the pocket and back out round the tip (a V in every lane there); the outer
#: pass's footprint (and gap fill, for patches over its minimum area) takes what is left.
#: The pass counts stay the whole chord's (counted without the pockets, the Thames's sections
#: changed: 14.9 → 17.2 waypoints/km); piers' and islands' side channels keep their passes.
POCKET_WIDTH_S = 4.0
POCKET_STATIONS = 8


#: The reach's far end as a wedge: where the chord shrinks by at least WEDGE_SLOPE metres per metre
#: along the centreline (both banks closing at over 45°) for at least WEDGE_STATIONS stations to the
#: last, and the last station's chord is under WEDGE_SQUEEZE·s per pass the wedge's first station
#: needs, the lanes end with their U-turns where the wedge starts instead of all fanning into its
#: point (every lane kinked, the U-turns squeezed to a fraction of s apart: the Vistula's 37 lanes
#: into 59 m); gap fill sweeps the wedge. Other ends stay: cut, the Rhine's (1 station) and the
#: Thames's (4) turned 1-5°/km more, the Rhine crop's (5 stations, 22 lanes into 70 m) 230 → 273.
WEDGE_SLOPE = 2.0
WEDGE_STATIONS = 5
WEDGE_SQUEEZE = 0.25


def wedge_start(sts: list[Station], objective: FewestPasses) -> int:
    """How many of ``sts`` the lanes run on: all, or up to the start of the far end's wedge
    (WEDGE_SLOPE, WEDGE_STATIONS, WEDGE_SQUEEZE)."""
    k = len(sts)
    while k > 2 and sts[k - 2].free_length_m - sts[k - 1].free_length_m >= \
            WEDGE_SLOPE * (sts[k - 1].u_m - sts[k - 2].u_m):
        k -= 1
    squeezed = sts[-1].free_length_m < WEDGE_SQUEEZE * objective.spacing_m * objective.passes(sts[k - 1])
    return k if len(sts) - k >= WEDGE_STATIONS and squeezed else len(sts)


def without_pockets(sts: list[Station], spacing_m: float, water: shapely.Polygon) -> list[Station]:
    """The stations with their pockets' intervals left out (see POCKET_WIDTH_S): the land beside
    a pocket is the bank's (a groyne), not an island's or a pier's (a hole in ``water``)."""
    holes = shapely.MultiPolygon([shapely.Polygon(r) for r in water.interiors])
    split = np.asarray([len(st.intervals) > 1 for st in sts])
    drop = np.zeros((len(sts), 2), bool)  # (right edge, left edge)
    i = 0
    while i < len(sts):
        if not split[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(sts) and split[j + 1]:
            j += 1
        if j - i + 1 <= POCKET_STATIONS:
            for side, k in ((0, 0), (1, -1)):
                if max(sts[r].intervals[k][1] - sts[r].intervals[k][0] for r in range(i, j + 1)) \
                        > POCKET_WIDTH_S * spacing_m:
                    continue
                # The land between the edge interval and the next: in a hole, it is an island's.
                land = [sts[r].point((sts[r].intervals[0][1] + sts[r].intervals[1][0]) / 2.0) if side == 0 else
                        sts[r].point((sts[r].intervals[-2][1] + sts[r].intervals[-1][0]) / 2.0)
                        for r in range(i, j + 1)]
                xy = np.asarray(land, float)
                if holes.is_empty or not shapely.contains_xy(holes, xy[:, 0], xy[:, 1]).any():
                    drop[i : j + 1, side] = True
        i = j + 1
    out = list(sts)
    for r in np.nonzero(drop.any(axis=1))[0]:
        iv = list(sts[r].intervals)
        if drop[r, 0] and len(iv) > 1:
            iv = iv[1:]
        if drop[r, 1] and len(iv) > 1:
            iv = iv[:-1]
        out[r] = dataclasses.replace(sts[r], intervals=tuple(iv))
    return out


def pass_point(st: Station, k: int, n: int, spacing_m: float, margin_m: float,
               slack_m: float = 0.0) -> tuple[float, float]:
    """Pass k of n across a station, counted from the right bank.

    The outer passes run where the footprint's edge meets the bank, less
    ``slack_m`` (the cross-track tolerance: a leg may cut that far inside the line).
    """
    f = st.free_length_m
    e0 = min(max(0.0, spacing_m / 2.0 - margin_m - INSET_M - slack_m), f / 2.0)
    pos = f / 2.0 if n == 1 else e0 + k * (f - 2 * e0) / (n - 1)
    return st.at_free_coordinate(pos)


def lane_points(seg: list[Station], n: int, spacing_m: float, margin_m: float, slack_m: float = 0.0,
                seed: np.ndarray | None = None) -> FloatArray:
    """Points of n passes across every station of ``seg``: array (stations, n, 2).

    Passes are spread evenly over the free chord (:func:`pass_point`). Where
    islands split the chord, a pass stays in the channel it is in as long as that
    channel goes on (instead of hopping across the island whenever the channels'
    widths shift, which the legaliser then routed round the island's tip), and the
    passes in each channel are spread evenly across it. ``seed``: the passes each channel
    holds at the first station if it is beside an island (else: the even spread's).
    """
    out = np.empty((len(seg), n, 2))
    one = [i for i, st in enumerate(seg) if len(st.intervals) == 1]
    if one:  # pass_point on every single-channel station at once
        c1 = np.asarray([seg[i].centre for i in one], float)
        n1 = np.asarray([seg[i].normal for i in one], float)
        a1 = np.asarray([seg[i].intervals[0][0] for i in one], float)
        f1 = np.asarray([seg[i].free_length_m for i in one], float)
        e1 = np.minimum(max(0.0, spacing_m / 2.0 - margin_m - INSET_M - slack_m), f1 / 2.0)
        pos = (f1 / 2.0)[:, None] if n == 1 else e1[:, None] + np.arange(n)[None, :] * ((f1 - 2 * e1) / (n - 1))[:, None]
        t1 = a1[:, None] + np.clip(pos, 0.0, f1[:, None])
        out[one] = c1[:, None, :] + t1[:, :, None] * n1[:, None, :]
    prev_t: FloatArray | None = None
    ahead = shares_ahead(seg, spacing_m, margin_m)
    for i, st in enumerate(seg):
        if len(st.intervals) == 1:
            pts = out[i].copy()
        else:
            pts = np.asarray([pass_point(st, k, n, spacing_m, margin_m, slack_m) for k in range(n)], float)
        c, nrm = np.asarray(st.centre), np.asarray(st.normal)
        if i == 0 and seed is not None and len(seed) == len(st.intervals) > 1 and int(seed.sum()) == n:
            _spread(pts, np.repeat(np.arange(len(seed)), seed), np.asarray(st.intervals), c, nrm, spacing_m,
                    margin_m, slack_m)
        elif len(st.intervals) > 1 and prev_t is not None:
            t = (pts - c) @ nrm
            iv = np.asarray(st.intervals)
            natural = np.searchsorted(iv[:, 0], t + 1e-9) - 1
            stay = np.searchsorted(iv[:, 0], prev_t + 1e-9) - 1
            inside = (stay >= 0) & (prev_t <= iv[np.clip(stay, 0, None), 1])
            # Outside every channel (an island's tip, a channel narrowing past it): the nearest one,
            # not the one the even spread would give (across the island, routed round its tip).
            off = np.maximum(iv[None, :, 0] - prev_t[:, None], prev_t[:, None] - iv[None, :, 1])
            which = np.where(inside, stay, np.argmin(off, axis=1))
            which = np.maximum.accumulate(which)  # passes keep their right-to-left order
            which = channel_shares(np.bincount(which, minlength=len(iv)), iv, spacing_m, margin_m, ahead[i])
            if np.any(which != natural):
                _spread(pts, which, iv, c, nrm, spacing_m, margin_m, slack_m)
        out[i] = pts
        prev_t = (pts - c) @ nrm
        if i + 1 < len(seg):
            # The same points in the next station's chord coordinate.
            nxt = seg[i + 1]
            prev_t = (pts - np.asarray(nxt.centre)) @ np.asarray(nxt.normal)
    return out


def _spread(pts: FloatArray, which: np.ndarray, iv: FloatArray, c: FloatArray, nrm: FloatArray, spacing_m: float,
            margin_m: float, slack_m: float) -> None:
    """Passes (``pts``, in place) spread evenly across their channels (``which``: the channel of each)."""
    e0 = min(max(0.0, spacing_m / 2.0 - margin_m - INSET_M - slack_m), spacing_m / 2.0)
    for j in np.unique(which):
        ks = np.nonzero(which == j)[0]
        a, b = iv[j]
        e = min(e0, (b - a) / 2.0)
        tt = np.asarray([(a + b) / 2.0]) if len(ks) == 1 else np.linspace(a + e, b - e, len(ks))
        pts[ks] = c + tt[:, None] * nrm


def shares_ahead(seg: list[Station], spacing_m: float, margin_m: float) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per station beside islands, the most passes each channel is short of at SHARE_SLACK · s and
    needs at s (as :func:`channel_shares` counts them) from there to SHARE_AHEAD_M further down,
    as long as the chord has the same number of channels (matched in order); None elsewhere."""
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(seg)
    edge = 2.0 * (INSET_M + min(margin_m, spacing_m / 2.0))
    k = np.asarray([len(st.intervals) for st in seg])
    u = np.asarray([st.u_m for st in seg])
    for i in np.nonzero(k > 1)[0]:
        j = i
        while j + 1 < len(seg) and k[j + 1] == k[i] and u[j + 1] - u[i] <= SHARE_AHEAD_M:
            j += 1
        reach = np.asarray([[b - a for a, b in seg[r].intervals] for r in range(i, j + 1)]) + edge
        out[i] = (np.ceil(reach / (SHARE_SLACK * spacing_m) - SLACK_PASSES).astype(int).max(axis=0),
                  np.ceil(reach / spacing_m - SLACK_PASSES).astype(int).max(axis=0))
    return out


def channel_shares(counts: np.ndarray, iv: FloatArray, spacing_m: float, margin_m: float,
                   ahead: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The channel of each pass (right to left) beside islands, from the passes each channel
    holds (``counts``, the channels ``iv``): a channel with fewer than it needs
    (:class:`FewestPasses` on its own, at SHARE_SLACK · s) takes passes from a neighbouring
    channel that has more than it needs at s, one at a time (each such pass crosses the
    island between them). ``ahead``: the channels' (short, need) counts further down
    (:func:`shares_ahead`), taken where they are larger."""
    cnt = counts.astype(int).copy()
    reach = (iv[:, 1] - iv[:, 0]) + 2.0 * (INSET_M + min(margin_m, spacing_m / 2.0))
    need = np.maximum(1, np.ceil(reach / spacing_m - SLACK_PASSES)).astype(int)
    short = np.maximum(1, np.ceil(reach / (SHARE_SLACK * spacing_m) - SLACK_PASSES)).astype(int)
    if ahead is not None:  # the most each channel will be short of, and need, further down
        short, need = np.maximum(short, ahead[0]), np.maximum(need, ahead[1])
    for _ in range(int(cnt.sum())):
        moved = False
        for j in np.nonzero(cnt < short)[0]:
            donors = [d for d in (j - 1, j + 1) if 0 <= d < len(cnt) and cnt[d] > need[d]]
            if donors:
                d = max(donors, key=lambda d: cnt[d] - need[d])
                cnt[d] -= 1
                cnt[j] += 1
                moved = True
        if not moved:
            break
    return np.repeat(np.arange(len(cnt)), cnt)


def smooth_lanes(seg: list[Station], grid: FloatArray, sigma_m: float, spacing_m: float) -> FloatArray:
    """Smooth the passes of a section (grid: stations × n × 2), keeping neighbours within s.

    The outer passes keep to the banks (their bulges are water to cover) and are
    smoothed over ``sigma_m`` only; the inner ones over INNER_SIGMA_PER_S spacings,
    so a jetty or a pier that narrows the chord bends the passes next to it, not
    all n. Then, across every single-channel station, no two neighbouring passes
    are more than GAP_SLACK · s apart, so smoothing opens no more than a sliver.
    """
    n = grid.shape[1]
    out = grid.copy()
    for k in range(n):
        edge = k in (0, n - 1) or n < 5  # narrow: every pass is near a bank
        out[:, k] = smooth_across(seg, grid[:, k], sigma_m if edge else max(sigma_m, INNER_SIGMA_PER_S * spacing_m))
    if n < 3:
        return out
    c = np.asarray([st.centre for st in seg], float)
    nrm = np.asarray([st.normal for st in seg], float)
    t = np.einsum("ikj,ij->ik", out - c[:, None, :], nrm)
    single = np.asarray([len(st.intervals) == 1 for st in seg])
    # Neighbours in the same channel: beside islands the passes are spread per
    # channel (lane_points), and the clamp below must not pull a pass across an island.
    chan = np.zeros((len(seg), n), int)
    for i in np.nonzero(~single)[0]:
        lo = np.asarray([a for a, _ in seg[i].intervals])
        chan[i] = np.searchsorted(lo, t[i] + 1e-6) - 1
    g = GAP_SLACK * spacing_m
    for k in range(1, n):  # from the right bank leftwards, then back
        same = chan[:, k] == chan[:, k - 1]
        t[:, k] = np.where(same, np.minimum(t[:, k], t[:, k - 1] + g), t[:, k])
    for k in range(n - 2, -1, -1):
        same = chan[:, k] == chan[:, k + 1]
        t[:, k] = np.where(same, np.maximum(t[:, k], t[:, k + 1] - g), t[:, k])
    return np.asarray(c[:, None, :] + t[:, :, None] * nrm[:, None, :], float)


def pass_tolerances(seg: list[Station], grid: FloatArray, params: PlanParams) -> list[float | None]:
    """Cross-track tolerance per pass of a section (grid: stations × n × 2); None: the plan's.

    A pass with a neighbour on either side along every chord (at least 1.5 of the
    chord's pass spacings from the free water's edge: bank, pier, island) may be cut by up to ``params.inner_tolerance_m``, but only as far as
    its neighbours are closer than the footprint (pass counts round up, so they
    mostly are): the strip between them stays swept. Passes by the edge keep the
    plan's tolerance (their outer side is the bank's strip).
    """
    n = grid.shape[1]
    c = np.asarray([st.centre for st in seg], float)
    nrm = np.asarray([st.normal for st in seg], float)
    t = np.einsum("ikj,ij->ik", grid - c[:, None, :], nrm)
    clear = np.full(n, np.inf)
    for i, st in enumerate(seg):
        ends = np.asarray(st.intervals, float).ravel()
        local = max(st.free_length_m / n, 1e-6)  # this chord's spacing between passes
        clear = np.minimum(clear, np.abs(t[i][:, None] - ends[None, :]).min(axis=1) / local)
    gap = np.abs(np.diff(t, axis=1)).mean(axis=0) if n > 1 else np.zeros(0)
    out: list[float | None] = []
    for k in range(n):
        widest = max(gap[k - 1] if k > 0 else 0.0, gap[k] if k < n - 1 else 0.0)
        tol = min(params.inner_tolerance_m, 0.5 * params.tolerance_m + params.footprint - widest)
        out.append(float(tol) if clear[k] >= 1.5 and tol > params.tolerance_m else None)
    return out


def pass_bands(seg: list[Station], grid: FloatArray, params: PlanParams,
               forward: list[bool]) -> list[tuple[float, float] | None]:
    """How far pass k's legs may leave its line, per pass (Run.straddle); None: on the line.

    Fractions of the tolerance, (right, left) of the pass's direction. Moving away
    from a neighbour opens the gap between them: each of the two may take half of
    what the mean gap leaves of the footprint (pass counts round up, so the gap is
    mostly narrower). An outer pass runs where the footprint's edge reaches past the
    bank by the tolerance (:func:`pass_point`), so towards its neighbour it may take
    the whole tolerance. A single pass stays on the line (Douglas–Peucker).
    ``forward[k]``: pass k runs downriver (its left is the left bank).
    """
    n = grid.shape[1]
    out: list[tuple[float, float] | None] = [None] * n
    if n < 2:
        return out
    c = np.asarray([st.centre for st in seg], float)
    nrm = np.asarray([st.normal for st in seg], float)
    t = np.einsum("ikj,ij->ik", grid - c[:, None, :], nrm)
    tol = max(params.tolerance_m, 1e-9)
    gap = np.abs(np.diff(t, axis=1)).mean(axis=0)  # gap[k]: between passes k and k + 1
    room = np.clip(0.5 * (params.footprint - gap) / tol, 0.0, 1.0)
    for k in range(n):
        right = room[k] if k < n - 1 else 1.0  # moving right opens the gap to pass k + 1 on the left
        left = room[k - 1] if k > 0 else 1.0
        band = (-float(right), float(left))
        out[k] = band if forward[k] else (-band[1], -band[0])
    return out




@dataclass
class Layout:
    """A section's lanes: grid (stations × lanes × 2) in column order from the right bank.

    An even pass count n has n + 1 lanes, the middle one a transit: every
    cross-section is crossed an odd number of times. Lane k runs downriver when k is
    even (a snake from either bank starts and ends on an even column, since the
    count is odd), so ``bands`` are computed for that direction.
    """

    seg: list[Station]
    n: int
    grid: FloatArray
    roles: list[str]
    tols: list[float | None]
    bands: list[tuple[float, float] | None]

    @property
    def need(self) -> list[int]:
        """Passes each station needs (FewestPasses), for where a ramp may start early."""
        return [FewestPasses(self.spacing_m, self.margin_m).passes(st) for st in self.seg]

    spacing_m: float = 10.0
    margin_m: float = 3.0


def section_layout(seg: list[Station], n: int, params: PlanParams, sigma: float,
                   seed: np.ndarray | None = None) -> Layout:
    """The lanes of a section with n passes; ``seed``: the lanes (passes, and the middle transit
    of an even n) each channel holds at its first station if that is beside an island."""
    s, m = params.spacing_m, params.margin_m
    if seed is not None and n % 2 == 0:  # the transit is not a pass: down the free chord's middle
        st = seg[0]
        mid = st.free_length_m / 2.0
        seed = seed.copy()
        seed[int(np.searchsorted(np.cumsum([b - a for a, b in st.intervals]), mid))] -= 1
        if seed.min() < 0:
            seed = None
    grid = smooth_lanes(seg, lane_points(seg, n, s, m, params.tolerance_m, seed), sigma, s)
    tols = pass_tolerances(seg, grid, params)
    if n % 2:
        bands = pass_bands(seg, grid, params, [k % 2 == 0 for k in range(n)])
        return Layout(seg, n, grid, ["survey"] * n, tols, bands, s, m)
    j = n // 2
    col = [k if k < j else k + 1 for k in range(n)]
    bands = pass_bands(seg, grid, params, [c % 2 == 0 for c in col])
    full = np.concatenate([grid[:, :j], middle_points(seg)[:, None, :], grid[:, j:]], axis=1)
    roles = ["survey"] * j + ["transit"] + ["survey"] * (n - j)
    return Layout(seg, n, full, roles, tols[:j] + [None] + tols[j:], bands[:j] + [EITHER_SIDE] + bands[j:], s, m)


def channel_counts(sts: list[Station], rows: FloatArray, nint: int) -> np.ndarray | None:
    """Lanes per channel on rows (rows × lanes × 2) beside islands with ``nint`` channels, if the
    same on every row (rows with other channels left out) and in order; else None."""
    ch = lane_channels(sts, rows)
    out: np.ndarray | None = None
    for st, r in zip(sts, ch, strict=True):
        if len(st.intervals) != nint:
            continue
        if r.min() < 0 or np.any(np.diff(r) < 0):
            return None
        k = np.bincount(r, minlength=nint)
        if out is not None and not np.array_equal(out, k):
            return None
        out = k
    return out


def fit_pairs(target: np.ndarray, cap: np.ndarray, j: int) -> np.ndarray | None:
    """Pairs per channel, j in all, each ≤ ``cap`` and near half the ``target`` difference in lanes."""
    p = np.clip(target // 2, 0, np.maximum(cap, 0))
    while p.sum() > j:
        k = int(np.argmax(np.where(p > 0, p - target / 2.0, -np.inf)))
        p[k] -= 1
    while p.sum() < j:
        room = np.where(p < cap, target / 2.0 - p, -np.inf)
        if not np.isfinite(room).any():
            return None
        p[int(np.argmax(room))] += 1
    return np.asarray(p, int)


def lane_channels(sts: list[Station], rows: FloatArray) -> np.ndarray:
    """The free interval of each lane point (rows × lanes × 2, one row per station): rows × lanes,
    −1 outside every interval."""
    out = np.full(rows.shape[:2], -1, int)
    for r, st in enumerate(sts):
        t = (rows[r] - np.asarray(st.centre)) @ np.asarray(st.normal)
        iv = np.asarray(st.intervals)
        k = np.searchsorted(iv[:, 0], t + 1e-6) - 1
        ok = (k >= 0) & (t <= iv[np.clip(k, 0, None), 1] + 1e-6)
        out[r] = np.where(ok, k, -1)
    return out


#: A pair that ends (starts) where sections join U-turns at least 2·turn_radius_m across,
#: this far inside its neighbours (a fraction of that width), where the chord has the room ...
UTURN_CLEAR_FRACTION = 0.1
#: ... taken from the other gaps, which keep at least this fraction of theirs; the narrower
#: section's lanes ease back to their own places over this many stations past the ramp.
UTURN_KEEP_GAPS = 0.5
UTURN_EASE_STATIONS = 2


def uturn_layout(nar: FloatArray, xs: list[int], width_m: float, groups: list[tuple[int, int]] | None = None,
                 ) -> tuple[FloatArray, list[tuple[FloatArray, FloatArray]]]:
    """The narrower layout (rows × lanes × 2) with room for a U-turn ``width_m`` across between
    lanes x and x + 1 for each x in ``xs``: those gaps widen to the width plus the clearance each
    side, the other gaps narrow to make room (keeping UTURN_KEEP_GAPS of theirs, so on a narrow
    chord the turn is as wide as the water allows); the lanes stay on the polyline through them.
    Returns the moved lanes and, per x, the pair's two lanes (beside x, beside x + 1).
    ``groups``: column ranges [g0, g1) of the channels beside islands, each laid out on its own
    (no lane moves across an island)."""
    if groups is not None:
        out = nar.copy()
        both: list[tuple[FloatArray, FloatArray]] = [(np.empty((len(nar), 2)), np.empty((len(nar), 2))) for _ in xs]
        for g0, g1 in groups:
            mine = [i for i, x in enumerate(xs) if g0 <= x < g1]
            if mine:
                out[:, g0:g1], got = uturn_layout(nar[:, g0:g1], [xs[i] - g0 for i in mine], width_m)
                for i, q in zip(mine, got, strict=True):
                    both[i] = q
        return out, both
    out = nar.copy()
    pairs: list[tuple[FloatArray, FloatArray]] = [(np.empty((len(nar), 2)), np.empty((len(nar), 2))) for _ in xs]
    clear = UTURN_CLEAR_FRACTION * width_m
    for r in range(len(nar)):
        pts = nar[r]
        g = np.hypot(*np.diff(pts, axis=0).T)
        t = np.concatenate([[0.0], np.cumsum(g)])
        want = g.copy()
        for x in xs:
            want[x] = max(g[x], width_m + 2 * clear)
        others = np.ones(len(g), bool)
        others[xs] = False
        rest = float(g[others].sum())
        extra = float((want - g).sum())
        room = (1.0 - UTURN_KEEP_GAPS) * rest
        if extra > room:  # as wide as the other gaps can give
            want[xs] = g[xs] + (want[xs] - g[xs]) * (room / extra)
            extra = room
        if rest > 0:
            want[others] = g[others] * (1.0 - extra / rest)
        t2 = np.concatenate([[0.0], np.cumsum(want)])

        def at(v: FloatArray, t: FloatArray = t, pts: FloatArray = pts) -> FloatArray:
            return np.stack([np.interp(v, t, pts[:, 0]), np.interp(v, t, pts[:, 1])], axis=-1)

        out[r] = at(t2)
        for i, x in enumerate(xs):
            c = min(clear, want[x] / 3.0)
            pairs[i][0][r], pairs[i][1][r] = at(np.asarray([t2[x] + c, t2[x + 1] - c]))
    return out, pairs


@dataclass
class _Lane:
    chunks: list[tuple[FloatArray, str, float | None, tuple[float, float] | None]]
    top: int | None = None  # the lane joined at this lane's upriver end (None: the start or unjoined)
    bottom: int | None = None


class _Snake:
    """Lanes of joined sections, in one continuous path from the first lane's top to the last's bottom."""

    def __init__(self, first: Layout, flip: bool, upto: int) -> None:
        self.lanes: list[_Lane] = []
        self.flip = flip
        c = first.grid.shape[1]
        self.present = [self._new() for _ in range(c)]
        self.parent = list(range(c))
        self.start = self.present[c - 1 if flip else 0]
        for k in range(0 if flip else 1, c - 1, 2):  # top joins in the snake's order
            self._join(self.present[k], self.present[k + 1], "top")
        self.add_rows(first, 0, upto, list(range(c)))

    def _new(self) -> int:
        self.lanes.append(_Lane([]))
        return len(self.lanes) - 1

    def _find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def _join(self, a: int, b: int, end: str) -> bool:
        ra, rb = self._find(a), self._find(b)
        if ra == rb:
            return False
        self.parent[ra] = rb
        if end == "top":
            self.lanes[a].top, self.lanes[b].top = b, a
        else:
            self.lanes[a].bottom, self.lanes[b].bottom = b, a
        return True

    def add_rows(self, lay: Layout, r0: int, r1: int, cols: list[int], pts: FloatArray | None = None,
                 on_line: frozenset[int] = frozenset()) -> None:
        """Rows r0..r1-1 of ``lay`` (or ``pts``: rows × lanes) to the present lanes, lane i from column cols[i];
        lanes in ``on_line`` (columns): waypoints on the line at the plan's tolerance (where the gaps are
        not the layout's: its tolerances and bands would open a hole)."""
        g = lay.grid[r0:r1] if pts is None else pts
        for i, lane in enumerate(self.present):
            k = cols[i]
            tol, band = (None, None) if k in on_line and lay.roles[k] == "survey" else (lay.tols[k], lay.bands[k])
            self.lanes[lane].chunks.append((g[:, i if pts is not None else k], lay.roles[k], tol, band))

    def join(self, a: Layout, b: Layout, params: PlanParams, sigma: float) -> Layout | None:
        """Join section ``a``'s lanes (its rows but the last, b's first station, already added)
        to ``b``'s: over JOIN_RAMP_STATIONS stations the lanes ramp from the wider layout to
        the narrower one, while the pairs of lanes that end (or start) there close in (open
        out) between their neighbours. The ramp lies where the stations need no more than
        the narrower count: in the narrower section, and in the wider one as far as its
        stations there are as narrow (the pairs then run no further than they must).

        Beside islands (the same channels all round the boundary) each pair ends (starts) in
        one channel and every other lane keeps to its channel: b's lanes (and the other count's
        on the ramp) are laid out from a's lanes per channel, less (plus) the pairs
        (:func:`fit_pairs`). Returns b's layout as joined (None: not joined)."""
        w = JOIN_RAMP_STATIONS
        ca, cb = a.grid.shape[1], b.grid.shape[1]
        ramp = np.asarray([3 * x * x - 2 * x ** 3 for x in np.linspace(0.0, 1.0, w)])[:, None, None]
        r1 = len(a.seg) - 1  # a's rows before b's first station
        drop = (ca, a.n) > (cb, b.n)
        narrow_n = b.n if drop else a.n
        if drop:  # the ramp may start this many rows before b
            need = a.need[r1 - w : r1]
            early = next((x for x in range(w) if all(v <= narrow_n for v in need[x:])), w)
            ma = w - early
        else:  # ... or end this many rows into b
            need = b.need[:w]
            ma = w - next((x for x in range(w) if need[x] > narrow_n), w)
        mb = w - ma  # ramp rows in a, in b
        w2 = UTURN_EASE_STATIONS
        j = abs(ca - cb) // 2
        ramp_sts = a.seg[r1 - ma : r1] + b.seg[:mb]
        nint = len(b.seg[0].intervals)
        seed_a: np.ndarray | None = None  # beside islands: the lanes per channel of a's and b's counts
        seed_b: np.ndarray | None = None
        ease_sts: list[Station] = []
        ease_rows = b.grid[:0]
        if nint > 1:
            if drop:
                ease_sts, ease_rows = b.seg[mb : mb + w2], b.grid[mb : mb + w2]
            else:
                r0 = max(0, r1 - ma - w2 - 1)
                ease_sts, ease_rows = a.seg[r0 : r1 - ma], a.grid[r0 : r1 - ma]
            own_a = channel_counts(a.seg[r1 - ma : r1 + 1] + ([] if drop else ease_sts),
                                   np.concatenate([a.grid[r1 - ma : r1 + 1]] + ([] if drop else [ease_rows])), nint)
            own_b = channel_counts(b.seg[: max(mb, 1)], b.grid[: max(mb, 1)], nint)
            if own_a is None or own_b is None:
                return None
            if drop:
                per = fit_pairs(own_a - own_b, (own_a - 1) // 4, j)
                seed_b = None if per is None else own_a - 2 * per
            else:
                per = fit_pairs(own_b - own_a, own_a // 2, j)
                seed_b = None if per is None else own_a + 2 * per
            if seed_b is None:
                return None
            seed_a = own_a
            if not np.array_equal(seed_b, own_b):
                b = section_layout(b.seg, b.n, params, sigma, seed_b)
        # Both layouts on the ramp's stations: rows × lanes of the wider and the narrower count.
        parts_w, parts_n = [], []
        if ma:
            on_a = a.grid[r1 - ma : r1]
            r_s = max(0, r1 - 4 * w)
            while nint > 1 and len(a.seg[r_s].intervals) != nint:
                r_s += 1
            other = section_layout(a.seg[r_s:r1], b.n, params, sigma, seed_b).grid[-ma:]
            parts_w.append(on_a if drop else other)
            parts_n.append(other if drop else on_a)
        if mb:
            on_b = b.grid[:mb]
            other = section_layout(b.seg[: min(len(b.seg), 4 * w)], a.n, params, sigma, seed_a).grid[:mb]
            parts_w.append(other if drop else on_b)
            parts_n.append(on_b if drop else other)
        wide = np.concatenate(parts_w)
        nar = np.concatenate(parts_n)
        groups: list[tuple[int, int]] | None = None
        if nint == 1:
            pairs = self._pick(ca, j, ending=drop)
        else:  # beside islands: each pair in one channel, every other lane in its own channel throughout
            if drop:
                ease_rows = b.grid[mb : mb + w2]
            same = [k for k, st in enumerate(ease_sts) if len(st.intervals) == nint]
            picked = self._pick_channels(lane_channels(ramp_sts, wide),
                                         np.concatenate([lane_channels(ramp_sts, nar),
                                                         lane_channels([ease_sts[k] for k in same], ease_rows[same])]),
                                         j, ending=drop)
            pairs, groups = picked if picked is not None else (None, None)
        if pairs is None:
            return None
        if ma:
            self._trim(ma)
        c_wide = max(ca, cb)
        gone = {k for p in pairs for k in (p, p + 1)} if drop else \
            {cols for p in pairs for cols in (p + 1 + 2 * sum(1 for d in pairs if d < p),
                                              p + 2 + 2 * sum(1 for d in pairs if d < p))}
        keep = [k for k in range(c_wide) if k not in gone]
        xs = [keep.index(k - 1) for k in sorted(gone) if k - 1 not in gone]  # the pairs' left neighbours
        width = 2.0 * params.turn_radius_m
        apart, pair_pts = uturn_layout(nar, xs, width, groups)
        full = np.empty_like(wide)  # the narrower layout in the wider one's lanes, the pairs between
        full[:, keep] = apart
        for k, (left, right) in zip([k for k in sorted(gone) if k - 1 not in gone], pair_pts, strict=True):
            full[:, k], full[:, k + 1] = left, right
        beside = frozenset(y for x in xs for y in (x, x + 1))  # the pairs' neighbours, narrower layout's columns
        # Next to the U-turns the narrower layout's lanes ease back from the pairs' room to their own.
        ease = np.asarray([3 * x * x - 2 * x ** 3 for x in np.linspace(0.0, 1.0, w2 + 2)[1:-1]])[:, None, None]
        if drop:
            self.add_rows(a, 0, 0, list(range(ca)), (1 - ramp) * wide + ramp * full)
            for p in pairs:
                self._join(self.present[p], self.present[p + 1], "bottom")
            self.present = [self.present[k] for k in keep]
            rows = b.grid[mb : mb + w2]
            self.add_rows(b, 0, 0, list(range(cb)), (1 - ease) * uturn_layout(rows, xs, width, groups)[0] + ease * rows,
                          on_line=beside)
            self.add_rows(b, mb + w2, len(b.seg) - 1, list(range(cb)))
        else:
            # From a row on a's own layout (the waypoints before it keep its tolerances), if a has the rows.
            n_e = min(w2 + 1, min(len(self.lanes[lane].chunks[-1][0]) for lane in self.present) - 1)
            if n_e > 1:
                grow = np.asarray([3 * x * x - 2 * x ** 3 for x in np.linspace(0.0, 1.0, n_e + 1)[:-1]])[:, None, None]
                r0 = r1 - ma - n_e
                self._trim(n_e)
                rows = a.grid[r0 : r0 + n_e]
                self.add_rows(a, 0, 0, list(range(ca)), grow * uturn_layout(rows, xs, width, groups)[0] + (1 - grow) * rows,
                              on_line=beside)
            present: list[int] = []
            for k in range(ca):
                present.append(self.present[k])
                if k in pairs:  # a new pair between a's lanes k and k + 1
                    new = [self._new(), self._new()]
                    self.parent.extend(new)
                    self._join(new[0], new[1], "top")
                    present.extend(new)
            self.present = present
            self.add_rows(b, 0, 0, list(range(cb)), (1 - ramp) * full + ramp * wide)
            self.add_rows(b, mb, len(b.seg) - 1, list(range(cb)))
        return b

    def _trim(self, w: int) -> None:
        """Drop the last w rows already added to the present lanes (the ramp replaces them)."""
        for lane in self.present:
            pts, role, tol, band = self.lanes[lane].chunks[-1]
            self.lanes[lane].chunks[-1] = (pts[:-w], role, tol, band)

    def _pick(self, c: int, j: int, ending: bool) -> list[int] | None:
        """Where j pairs of neighbouring lanes end (pair k, k + 1) or start (after lane k), spread
        across the c lanes; None if they don't fit.

        Counted from the snake's first bank, a pair that ends starts on an even lane and a
        pair that starts comes after one: the lanes then stay joined as in a plain snake
        (1–2, 3–4, … at the top), so the last joins (0–1, 2–3, …) close one path, no loop.
        An ending pair keeps a lane either side (it closes in between them).
        """
        if j == 0:
            return []
        parity = 1 if self.flip else 0  # column k is snake lane c − 1 − k: same parity, c odd
        out: list[int] = []
        for i in range(j):
            centre = (i + 1) * c / (j + 1) - (1.0 if ending else 0.5)
            lo = out[-1] + (4 if ending else 2) if out else (1 if ending else 0)
            hi = c - 3 if ending else c - 2
            cand = sorted((k for k in range(lo, hi + 1) if k % 2 == parity), key=lambda k: abs(k - centre))
            if not cand:
                return None
            out.append(cand[0])
        return out

    def _pick_channels(self, wide: np.ndarray, nar: np.ndarray, j: int, ending: bool,
                       ) -> tuple[list[int], list[tuple[int, int]]] | None:
        """:meth:`_pick` beside islands, from the channel of every lane on the join's rows
        (``wide``, ``nar``: rows × lanes of the wider and the narrower layout, :func:`lane_channels`).
        Each channel must hold the same lanes on every row, the wider layout 2·k more in a
        channel where k pairs end (start) there, each pair with a neighbour either side in that
        channel: no lane crosses an island on the ramp. Returns the pairs and the narrower
        layout's column range of each channel (for :func:`uturn_layout`); None if they don't fit."""
        nch = int(max(wide.max(), nar.max())) + 1
        cw = {tuple(np.bincount(r, minlength=nch)) for r in wide}
        cn = {tuple(np.bincount(r, minlength=nch)) for r in nar}
        if len(cw) != 1 or len(cn) != 1 or (wide.min() < 0) or (nar.min() < 0):
            return None
        kw, kn = np.asarray(cw.pop(), int), np.asarray(cn.pop(), int)
        d = kw - kn
        if (d < 0).any() or (d % 2).any() or int(d.sum()) != 2 * j:
            return None
        parity = 1 if self.flip else 0
        edge = np.concatenate([[0], np.cumsum(kw if ending else kn)])  # a's columns of each channel
        out: list[int] = []
        for ch in np.nonzero(d)[0]:
            s0, e0 = int(edge[ch]), int(edge[ch + 1]) - 1
            mine: list[int] = []
            for i in range(int(d[ch]) // 2):
                centre = s0 + (i + 1) * (e0 - s0 + 1) / (d[ch] // 2 + 1) - (1.0 if ending else 0.5)
                lo = mine[-1] + (4 if ending else 2) if mine else s0 + (1 if ending else 0)
                hi = e0 - 2 if ending else e0 - 1
                cand = sorted((k for k in range(lo, hi + 1) if k % 2 == parity), key=lambda k: abs(k - centre))
                if not cand:
                    return None
                mine.append(cand[0])
            out.extend(mine)
        ends = np.concatenate([[0], np.cumsum(kn)])
        return out, [(int(ends[c]), int(ends[c + 1])) for c in range(nch) if ends[c + 1] > ends[c]]

    def finish(self) -> list[tuple[int, bool]] | None:
        """Join the last lanes' ends; the lanes in path order with their direction (True: downriver)."""
        c = len(self.present)
        for k in range(1 if self.flip else 0, c - 1, 2):
            if not self._join(self.present[k], self.present[k + 1], "bottom"):
                return None
        order: list[tuple[int, bool]] = []
        lane: int | None = self.start
        down = True
        while lane is not None:
            order.append((lane, down))
            nxt = self.lanes[lane].bottom if down else self.lanes[lane].top
            lane, down = nxt, not down
        return order if len(order) == len(self.lanes) else None


#: Lanes are reordered for the current only where it differs across a section by this much (m/s).
CURRENT_SPREAD_MPS = 0.05


def lane_along(lay: Layout, velocity: Callable[[FloatArray], FloatArray]) -> FloatArray:
    """Each lane's mean current along the reach (downriver +), from its points."""
    g = lay.grid
    pts = g.reshape(-1, 2)
    v = velocity(pts).reshape(g.shape)
    nrm = np.asarray([st.normal for st in lay.seg], float)
    tang = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    out: FloatArray = np.einsum("ikj,ij->ik", v, tang).mean(axis=0)
    return out


def for_current(lay: Layout, along: FloatArray) -> Layout:
    """The section's lanes reordered so that the snake (down on even columns, up on odd ones,
    from either bank) runs upriver in the slowest water (or the most adverse: near the banks)
    and downriver in the fastest (the thalweg). Each lane keeps its place across the river;
    only the order the path takes them in changes, so the U-turns between them cross the lanes
    between. Bands (right, left of the direction) are mirrored for lanes whose direction flips."""
    c = lay.grid.shape[1]
    if c < 3 or float(along.max() - along.min()) < CURRENT_SPREAD_MPS:
        return lay
    k_up = (c - 1) // 2
    slow = np.argsort(along, kind="stable")
    ups = sorted(int(k) for k in slow[:k_up])
    downs = sorted(int(k) for k in slow[k_up:])
    perm: list[int] = []
    for i in range(c):
        perm.append(downs[i // 2] if i % 2 == 0 else ups[i // 2])
    bands: list[tuple[float, float] | None] = []
    for j, k in enumerate(perm):
        b = lay.bands[k]
        bands.append(b if b is None or (j % 2) == (k % 2) else (-b[1], -b[0]))
    return dataclasses.replace(lay, grid=lay.grid[:, perm], roles=[lay.roles[k] for k in perm],
                               tols=[lay.tols[k] for k in perm], bands=bands)


class LCover:
    name = "lcover"

    def __init__(self, velocity: Callable[[FloatArray], FloatArray] | None = None, joins: bool = True) -> None:
        #: With a current (``velocity``: points → east, north m/s) the lanes of a section on its
        #: own go in the order the current favours (:func:`for_current`); ``joins`` False: every
        #: section on its own (no snakes across section ends). None: as in still water.
        self.velocity = velocity
        self.joins = joins

    def station_step_m(self, params: PlanParams) -> float:
        return params.delta_w

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        s, m = params.spacing_m, params.margin_m
        sts = frame.stations
        objective = FewestPasses(s, m)
        counts = [objective.passes(st) for st in sts]
        u = np.asarray([st.u_m for st in sts])
        sigma = line_sigma_m(frame, params)
        if params.min_cluster_m is None:
            k = wedge_start(sts, objective)
            return self._snakes(frame, without_pockets(sts[:k], s, frame.water), params, u[:k], counts[:k], sigma)
        groups = WidthClustering(params.min_cluster_m).clusters(u, counts)
        b = RunBuilder()
        clusters: list[Cluster] = []
        for c, (i0, i1, n) in enumerate(groups):
            i1x = min(i1 + 1, len(sts) - 1) if c + 1 < len(groups) else i1
            seg = sts[i0 : i1x + 1]
            st0 = seg[0]
            clusters.append(Cluster(st0.u_m, seg[-1].u_m, n,
                                    (st0.point(st0.intervals[0][0]), st0.point(st0.intervals[-1][1]))))
            lanes = list(range(n))
            grid = smooth_lanes(seg, lane_points(seg, n, s, m, params.tolerance_m), sigma, s)
            cur = b.cur
            if cur is not None:
                if np.hypot(*(grid[0, n - 1] - cur)) < np.hypot(*(grid[0, 0] - cur)):
                    lanes.reverse()
            tols = pass_tolerances(seg, grid, params)
            fwd = [True] * n
            for j, k in enumerate(lanes):
                fwd[k] = j % 2 == 0
            bands = pass_bands(seg, grid, params, fwd)
            for k in lanes:
                b.add(grid[:, k] if fwd[k] else grid[::-1, k], "survey", tolerance_m=tols[k],
                      straddle=bands[k])
            last_cluster = c + 1 == len(groups)
            if n % 2 == 0 and not (last_cluster and params.end_behaviour == "return"):
                b.add(middle_points(seg), "transit", straddle=EITHER_SIDE)
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit", straddle=EITHER_SIDE)
        return Proposal(b.runs, clusters)

    def _snakes(self, frame: ReachFrame, sts: list[Station], params: PlanParams, u: FloatArray,
                counts: list[int], sigma: float) -> Proposal:
        """Sections (choose_sections) whose lanes are joined into one snake where neighbouring
        sections allow (:func:`joinable`, :meth:`_Snake.join`); elsewhere each turns at its ends.
        ``sts``: the frame's stations without their pockets (:func:`without_pockets`)."""
        cache: dict[tuple[int, int, int], Layout] = {}

        def layouts_for(groups: list[tuple[int, int, int]]) -> list[Layout]:
            out = []
            for c, (i0, i1, n) in enumerate(groups):
                i1x = min(i1 + 1, len(sts) - 1) if c + 1 < len(groups) else i1
                if (i0, i1x, n) not in cache:
                    cache[(i0, i1x, n)] = section_layout(sts[i0 : i1x + 1], n, params, sigma)
                out.append(cache[(i0, i1x, n)])
            return out

        # The lines' own turning, measured on the cheapest sections' lanes, sets what the U-turns may add.
        first = ShortestSections(params.delta_w, 2.0 * params.spacing_m).clusters(u, counts)
        line, _ = lane_estimates(layouts_for(first[::3]), params.tolerance_m)  # every third: CPU
        channels = np.asarray([len(st.intervals) for st in sts])

        def waypoints(groups: list[tuple[int, int, int]]) -> float:
            return lane_estimates(layouts_for(groups), params.tolerance_m)[1] + WAYPOINT_EXTRA_PER_KM

        groups = choose_sections(u, counts, params, line, channels, waypoints)
        layouts = layouts_for(groups)
        if self.velocity is not None:
            velocity = self.velocity
            ok = [self.joins and joinable(a, b) for a, b in zip(layouts[:-1], layouts[1:], strict=True)]
            alone = [not ((k > 0 and ok[k - 1]) or (k < len(ok) and ok[k])) for k in range(len(layouts))]
            layouts = [for_current(lay, lane_along(lay, velocity)) if alone[k] else lay
                       for k, lay in enumerate(layouts)]
        clusters = [Cluster(lay.seg[0].u_m, lay.seg[-1].u_m, lay.n,
                            (lay.seg[0].point(lay.seg[0].intervals[0][0]), lay.seg[0].point(lay.seg[0].intervals[-1][1])))
                    for lay in layouts]
        b = RunBuilder()
        i = 0
        while i < len(layouts):
            snake = self._start(layouts[i], b.cur)
            j = i
            while self.joins and j + 1 < len(layouts) and joinable(layouts[j], layouts[j + 1]):
                joined = snake.join(layouts[j], layouts[j + 1], params, sigma)
                if joined is None:
                    break
                layouts[j + 1] = joined
                j += 1
            order = self._end(snake, layouts[j])
            if order is None:  # the joins made a loop: every section on its own
                for k in range(i, j + 1):
                    one = self._start(layouts[k], b.cur)
                    emit(b, one, self._end(one, layouts[k]) or [])
            else:
                emit(b, snake, order)
            i = j + 1
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit", straddle=EITHER_SIDE)
        return Proposal(b.runs, clusters)

    @staticmethod
    def _start(lay: Layout, cur: FloatArray | None) -> _Snake:
        flip = cur is not None and float(np.hypot(*(lay.grid[0, -1] - cur))) < float(np.hypot(*(lay.grid[0, 0] - cur)))
        return _Snake(lay, flip, len(lay.seg) - 1)

    @staticmethod
    def _end(snake: _Snake, last: Layout) -> list[tuple[int, bool]] | None:
        c = last.grid.shape[1]
        snake.add_rows(last, len(last.seg) - 1, len(last.seg), list(range(c)))
        return snake.finish()


def joinable(a: Layout, b: Layout) -> bool:
    """Whether sections a and b (downriver) may share lanes: single channel where they meet,
    counts within two lanes, both long enough for the ramp, and a pair to end or start."""
    w = JOIN_RAMP_STATIONS
    ca, cb = a.grid.shape[1], b.grid.shape[1]
    if abs(ca - cb) % 2 or abs(ca - cb) > 2 * max_join_pairs(min(ca, cb)) or min(len(a.seg), len(b.seg)) < 3 * w \
            or min(ca, cb) < 3:
        return False
    near = a.seg[-w - 1 :] + b.seg[: w + 1]
    return len({len(st.intervals) for st in near}) == 1  # beside islands: see _Snake.join


def emit(b: RunBuilder, snake: _Snake, order: list[tuple[int, bool]]) -> None:
    """The snake's lanes as runs, in path order: one run per piece of a lane with its own role/tolerance."""
    for lane, down in order:
        chunks = [ch for ch in snake.lanes[lane].chunks if len(ch[0])]
        pieces: list[tuple[FloatArray, str, float | None, tuple[float, float] | None]] = []
        for k, (pts, role, tol, band) in enumerate(chunks):
            if k + 1 < len(chunks):
                pts = np.vstack([pts, chunks[k + 1][0][:1]])
            if pieces and pieces[-1][1:] == (role, tol, band):
                pieces[-1] = (np.vstack([pieces[-1][0], pts[1:]]), role, tol, band)
            else:
                pieces.append((pts, role, tol, band))
        if not down:
            pieces = [(p[::-1], r, t, bd) for p, r, t, bd in pieces[::-1]]
        for pts, role, tol, band in pieces:
            if role == "survey":
                b.add(pts, "survey", tolerance_m=tol, straddle=band)
            else:
                b.add(pts, role, straddle=band)
