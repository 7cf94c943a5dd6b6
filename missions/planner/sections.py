"""L-Cover's sections: where passes start and end along the reach (:class:`ShortestSections`,
dynamic programming over boundaries), priced to keep the turning and waypoints in budget
(:func:`choose_sections`), boundaries moved off islands' tips (:func:`off_tips`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from missions.planner.base import (
    PlanParams,
)
from missions.planner.lanes import Layout
from missions.river.geo import FloatArray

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
#: ... and the waypoints' price never past this multiple of the passes' own length (Σ crossings ×
#: station share: the pattern's bound without its U-turns, bounds.py): issue 23 holds each plan
#: within 1.10 × its bound, and the sections' traversal leaves room for U-turns, ramps, transits
#: and gap fill. Thames 1.119 → 1.087 × bound, its waypoints 14.8 → 16.9 per km (over issue 14's
#: 15: the two targets do not meet there); no other shared river's waypoints set its price.
MAX_TRAVERSAL_TO_PASSES = 1.06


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


def station_shares(u: FloatArray) -> FloatArray:
    """Each station's share of the centreline: half the gap to each neighbour."""
    if len(u) < 2:
        return np.zeros(len(u))
    mids = np.concatenate([[u[0]], 0.5 * (u[1:] + u[:-1]), [u[-1]]])
    out: FloatArray = np.diff(mids)
    return out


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
    block_m = section_block_m(counts, params.delta_w)
    c = np.asarray(counts, int)
    passes = float(((c + (c % 2 == 0)) * station_shares(u)).sum())
    for _ in range(16):
        dp = ShortestSections(params.delta_w, price, block_m, min_blocks=max(blocks, 1), wide_passes=MIN_SECTION_PASSES)
        sections = off_tips(dp.clusters(u, counts), counts, channels, u, price)
        if not blocks:  # over the turning budget there: no short wide sections
            blocks = 1 if turns_ok(sections, traversed(sections)) else MIN_SECTION_BLOCKS
            if blocks > 1:
                dp = ShortestSections(params.delta_w, price, block_m, min_blocks=blocks, wide_passes=MIN_SECTION_PASSES)
                sections = off_tips(dp.clusters(u, counts), counts, channels, u, price)
        total = traversed(sections)
        base = min(base, total)
        if chosen and (total > (1.0 + MAX_LENGTH_FOR_TURNS) * base or (turning_pick is not None and total > MAX_TRAVERSAL_TO_PASSES * passes)):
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
#: MIN_SECTION_PASSES passes (but the reach's first and last) are at least this many blocks (50 m; a station on a narrow reach,
#: section_block_m) long: long enough to be joined (3·JOIN_RAMP_STATIONS stations) instead of turning every pass
#: at both ends of a short wide spot (Vistula 360 → 338°/km; from 8 passes the Roanoke's path
#: grew, 1.458 → 1.460; applied whatever the turning, the Neckar 2 m grid's grew 1.149 → 1.151).
MIN_SECTION_BLOCKS = 3
MIN_SECTION_PASSES = 12
#: Section boundaries every this many metres (ShortestSections' blocks; a block takes its widest
#: station's count). 20 m everywhere gave the Roanoke 1.118 → 1.101 × bound but the Thames 304°/km
#: and 17.6 waypoints/km, and one Vistula leg found no path through the free water ...
SECTION_BLOCK_M = 50.0
#: ... so only a narrow reach, whose median station needs fewer passes than this, has its
#: boundaries at every station: there two more lanes over a block's spare 40 m are a large part
#: of its length (the Roanoke, 3-7 passes at s = 10: 1.118 → 1.092 × bound, 99.33 % covered).
NARROW_PASSES = 8


def section_block_m(counts: list[int], delta_w_m: float) -> float:
    """Where sections may start and end: every SECTION_BLOCK_M, or every station on a narrow reach."""
    return delta_w_m if counts and float(np.median(counts)) < NARROW_PASSES else SECTION_BLOCK_M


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
    block_m: float = SECTION_BLOCK_M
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
