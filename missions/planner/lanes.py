"""L-Cover's lanes: how many passes a cross-section needs (:class:`FewestPasses`), where they
run across it (:func:`lane_points`, beside islands per channel), smoothed (:func:`smooth_lanes`), with
their tolerances and bands, and a section's :class:`Layout` (docs/planner.md, L-Cover)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import shapely

from missions.planner.base import (
    PlanParams,
    middle_points,
    smooth_across,
)
from missions.planner.frame import INSET_M, Station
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
