"""L-Cover: passes parallel to the banks, their number set by width clusters.

Cross-sections every Δw are clustered by the number of passes their width
needs at spacing s (the objective :class:`FewestPasses`); clusters shorter than
``min_cluster_m`` merge into the neighbour needing more passes
(:class:`WidthClustering`). In a cluster with n passes the boat runs n passes
back and forth: odd n ends at the cluster's far end, even n returns to its
start and then transits down the middle to the next cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions.geo import FloatArray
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

SLACK_PASSES = 0.02
#: Inner passes are smoothed over this many spacings (see LCover.propose).
INNER_SIGMA_PER_S = 4.0
#: Smoothed neighbouring passes may drift this much wider than s apart before they
#: are pulled together (a sliver of up to 0.15 s unswept, against a kink in both).
GAP_SLACK = 1.15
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


#: Turning per km of path (degrees) a plan should stay under: the river's own bends
#: plus the U-turns at section ends (issue 14: ≤ 300°/km).
TURNING_BUDGET_DEG_PER_KM = 300.0
#: ... but fewer U-turns may lengthen the path by at most this fraction: U-turns are
#: at line ends, not on the lines, and time on the water costs more.
MAX_LENGTH_FOR_TURNS = 0.05


def uturn_budget_deg_per_km(frame: ReachFrame) -> float:
    """What the U-turns may add per km: the budget less the centreline's own turning.

    At least 60°/km; :func:`choose_sections` also caps what the budget may cost in length.
    """
    c = np.asarray(frame.centreline.coords)
    d = np.diff(c, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    own = float(np.degrees(np.abs((np.diff(h) + np.pi) % (2 * np.pi) - np.pi)).sum()) / max(
        frame.centreline.length / 1000.0, 1e-9)
    return float(max(60.0, TURNING_BUDGET_DEG_PER_KM - own))


def choose_sections(u: FloatArray, counts: list[int], params: PlanParams,
                    budget_deg_per_km: float) -> list[tuple[int, int, int]]:
    """:class:`ShortestSections` with a U-turn price that keeps the U-turns in budget.

    The price of a U-turn is a Lagrange multiplier on the number of turns: it is
    doubled until 180° per traversal over the path stays under
    ``budget_deg_per_km``, but never so far that the path grows by more than
    MAX_LENGTH_FOR_TURNS over the cheapest price's (on a narrow meandering reach
    long sections would each take the largest count in them).
    """
    price = 2.0 * params.spacing_m
    chosen: list[tuple[int, int, int]] = []
    base = math.inf
    for _ in range(12):
        sections = ShortestSections(params.delta_w, price).clusters(u, counts)
        trav = np.asarray([n + (n % 2 == 0) for _, _, n in sections], float)
        length = np.asarray([max(u[i1] - u[i0], params.delta_w) for i0, i1, _ in sections])
        total = float((trav * length).sum())
        base = min(base, total)
        if chosen and total > (1.0 + MAX_LENGTH_FOR_TURNS) * base:
            break
        chosen = sections
        if 180.0 * trav.sum() / max(total / 1000.0, 1e-9) <= budget_deg_per_km:
            break
        price *= 2.0
    return chosen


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
    gave every short cluster the larger neighbour's count.
    """

    delta_w_m: float
    uturn_m: float
    block_m: float = 50.0
    lookback_m: float = 8000.0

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
            k = int(np.argmin(cost))
            best[j], arg[j] = cost[k], i0 + k
        out: list[tuple[int, int, int]] = []
        j = nb
        while j > 0:
            i = int(arg[j])
            out.append((int(starts[i]), int(ends[j - 1]), int(need[i:j].max())))
            j = i
        return out[::-1]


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


def lane_points(seg: list[Station], n: int, spacing_m: float, margin_m: float, slack_m: float = 0.0) -> FloatArray:
    """Points of n passes across every station of ``seg``: array (stations, n, 2).

    Passes are spread evenly over the free chord (:func:`pass_point`). Where
    islands split the chord, a pass stays in the channel it is in as long as that
    channel goes on (instead of hopping across the island whenever the channels'
    widths shift, which the legaliser then routed round the island's tip), and the
    passes in each channel are spread evenly across it.
    """
    out = np.empty((len(seg), n, 2))
    prev_t: FloatArray | None = None
    for i, st in enumerate(seg):
        pts = np.asarray([pass_point(st, k, n, spacing_m, margin_m, slack_m) for k in range(n)], float)
        c, nrm = np.asarray(st.centre), np.asarray(st.normal)
        if len(st.intervals) > 1 and prev_t is not None:
            t = (pts - c) @ nrm
            iv = np.asarray(st.intervals)
            which = np.searchsorted(iv[:, 0], t + 1e-9) - 1
            stay = np.searchsorted(iv[:, 0], prev_t + 1e-9) - 1
            inside = (stay >= 0) & (prev_t <= iv[np.clip(stay, 0, None), 1])
            which = np.where(inside, stay, np.clip(which, 0, len(iv) - 1))
            which = np.maximum.accumulate(which)  # passes keep their right-to-left order
            if np.any(which != (np.searchsorted(iv[:, 0], t + 1e-9) - 1)):
                e0 = min(max(0.0, spacing_m / 2.0 - margin_m - INSET_M - slack_m), spacing_m / 2.0)
                for j in np.unique(which):
                    ks = np.nonzero(which == j)[0]
                    a, b = iv[j]
                    e = min(e0, (b - a) / 2.0)
                    tt = np.asarray([(a + b) / 2.0]) if len(ks) == 1 else np.linspace(a + e, b - e, len(ks))
                    pts[ks] = c + tt[:, None] * nrm
        out[i] = pts
        prev_t = (pts - c) @ nrm
        if i + 1 < len(seg):
            # The same points in the next station's chord coordinate.
            nxt = seg[i + 1]
            prev_t = (pts - np.asarray(nxt.centre)) @ np.asarray(nxt.normal)
    return out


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


class LCover:
    name = "lcover"

    def station_step_m(self, params: PlanParams) -> float:
        return params.delta_w

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        s, m = params.spacing_m, params.margin_m
        sts = frame.stations
        objective = FewestPasses(s, m)
        counts = [objective.passes(st) for st in sts]
        u = np.asarray([st.u_m for st in sts])
        if params.min_cluster_m is not None:
            groups = WidthClustering(params.min_cluster_m).clusters(u, counts)
        else:
            groups = choose_sections(u, counts, params, uturn_budget_deg_per_km(frame))
        b = RunBuilder()
        sigma = line_sigma_m(frame, params)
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
