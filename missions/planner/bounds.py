"""Lower bounds of each pattern's own path length on a map (docs/planner.md, "Bounds").

The ideal (water area / footprint) is what a boat sweeping without overlap or turns
would need; no pattern reaches it on a narrow river. These bounds are what the
pattern itself cannot go below on this map, from its frame's cross-sections:

- L-Cover: a cross-section (station) needs n = FewestPasses.passes passes; a path from
  v_s crosses it an odd number of times when it ends beyond it and an even number when
  it ends before it (``far_end``: every station odd; ``return``: every station even, at
  least 2). Each crossing is at least the station's share of the centreline, so the
  bound is sum(c_i · Δu_i), c_i = n_i raised to the parity. Turns, ramps and gap fill
  come on top.
- T-Cover: lines at most s apart everywhere along them, so N ≥ G/s + 1 of them, G the
  reach's length measured on whichever of the free chord's two ends and its middle has
  gone furthest between stations (the outer bank of a bend); each line the free chord
  wide where it lies; between lines the boat moves down the reach, L in all: the free
  chords at N points evenly along G, summed, + L.
- Z-Cover: every leg goes down the reach at an angle θ ≥ θ0 from the downriver
  direction, so the path is at least (L − W) / cos θ0, W the typical width (the
  zig-zag starts and ends at a bank; zcover-fixed: its fixed angle).
"""

from __future__ import annotations

import math

import numpy as np

from missions.planner.base import PlanParams
from missions.planner.current import Current
from missions.planner.frame import INSET_M, ReachFrame
from missions.planner.lanes import FewestPasses
from missions.planner.timing import BoatModel


def station_weights(u: np.ndarray) -> np.ndarray:
    """Each station's share of the centreline: half the gap to each neighbour."""
    if len(u) < 2:
        return np.zeros(len(u))
    mids = np.concatenate([[u[0]], 0.5 * (u[1:] + u[:-1]), [u[-1]]])
    return np.diff(mids)


def lcover_crossings(frame: ReachFrame, params: PlanParams) -> tuple[np.ndarray, np.ndarray]:
    """(crossings per station with the plan's end parity, each station's share of the centreline)."""
    obj = FewestPasses(params.spacing_m, params.margin_m)
    n = np.asarray([obj.passes(st) for st in frame.stations], int)
    if params.end_behaviour == "return":
        c = np.where(n % 2 == 0, n, n + 1)
    else:
        c = np.where(n % 2 == 1, n, n + 1)
    u = np.asarray([st.u_m for st in frame.stations], float)
    return c, station_weights(u)


def lane_gaps(frame: ReachFrame, params: PlanParams, k: np.ndarray) -> np.ndarray:
    """(stations, len(k)): the gap between neighbouring lanes of a k-lane layout at each station.

    The pattern spreads its lanes (passes, and an even count's middle transit) evenly over the
    free chord, the outer ones ``e0`` in from its ends (:func:`missions.planner.lanes.pass_point`)."""
    s = params.spacing_m
    e0 = max(0.0, s / 2.0 - params.margin_m - INSET_M - params.tolerance_m)
    free = np.asarray([st.free_length_m for st in frame.stations], float)
    span = np.maximum(free - 2.0 * np.minimum(e0, free / 2.0), 0.0)
    out: np.ndarray = span[:, None] / np.maximum(np.asarray(k, float)[None, :] - 1.0, 1.0)
    return out


def lcover_lanes(frame: ReachFrame, params: PlanParams) -> tuple[np.ndarray, float]:
    """The cheapest lane counts k_i ≥ c_i (same parity) and their length: the L-Cover bound.

    Lanes start and end only in pairs, each pair joined by a U-turn across the gap between
    neighbouring lanes (:func:`lane_gaps`, at the larger of the two counts): going from k to
    k' lanes at a station costs |k − k'|/2 of them, and the reach's first and last stations
    (k_0 − 1)/2 and (k_end − 1)/2 (the lanes there are joined pairwise, but the one the path
    starts or ends on). Exact dynamic programming over the stations (docs/planner.md, Bounds).
    """
    c, w = lcover_crossings(frame, params)
    if not len(c):
        return c, 0.0
    ks = np.arange(int(c.min()), int(c.max()) + 1, 2)
    gaps = lane_gaps(frame, params, ks)
    big = np.maximum.outer(np.arange(len(ks)), np.arange(len(ks)))  # the larger count's index
    pairs = np.abs(np.subtract.outer(ks, ks)) / 2.0
    first = 0 if params.end_behaviour != "return" else 1  # ``return`` ends beside v_s: no end U-turns owed
    cost = np.where(ks >= c[0], ks * w[0] + gaps[0] * (ks - 1) / 2.0, np.inf)
    arg = np.zeros((len(c), len(ks)), int)
    for i in range(1, len(c)):
        step = cost[:, None] + pairs * gaps[i][big]  # from k (rows) to k' (columns)
        arg[i] = np.argmin(step, axis=0)
        cost = np.where(ks >= c[i], step[arg[i], np.arange(len(ks))] + ks * w[i], np.inf)
    if not first:
        cost = cost + gaps[-1] * (ks - 1) / 2.0
    j = int(np.argmin(cost))
    total = float(cost[j])
    out = np.empty(len(c), int)
    for i in range(len(c) - 1, -1, -1):
        out[i] = ks[j]
        j = int(arg[i, j])
    return out, total


def lcover_bound_m(frame: ReachFrame, params: PlanParams) -> float:
    return lcover_lanes(frame, params)[1]


#: T-Cover's bound measures the free chord's ends' track over this much either way (m).
END_SMOOTH_M = 25.0


def tcover_bound_m(frame: ReachFrame, params: PlanParams) -> float:
    sts = frame.stations
    u = np.asarray([st.u_m for st in sts], float)
    free = np.asarray([st.free_length_m for st in sts], float)
    length = float(u[-1] - u[0]) if len(u) > 1 else 0.0
    if length <= 0:
        return float(free.max(initial=0.0))
    # Lines at most s apart wherever they are, so at the free chord's ends too: on a bend the
    # outer end's track between stations is longer than the centreline's.
    right = np.asarray([st.point(st.intervals[0][0]) for st in sts], float)
    left = np.asarray([st.point(st.intervals[-1][1]) for st in sts], float)
    nrm = np.asarray([st.normal for st in sts], float)
    tang = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    mid_t = 0.5 * (tang[1:] + tang[:-1])
    mid_t /= np.maximum(np.hypot(*mid_t.T), 1e-12)[:, None]

    def along(p: np.ndarray) -> np.ndarray:  # across the previous chord, as the pattern measures its gaps
        # Over ±END_SMOOTH_M of stations: a wobbling bank or a bar's tip is not a longer track.
        k = max(1, round(END_SMOOTH_M / max(float(np.median(np.diff(u))), 1e-6)))
        d = np.einsum("ij,ij->i", np.diff(p, axis=0), mid_t)
        ker = np.ones(2 * k + 1) / (2 * k + 1)
        out: np.ndarray = np.abs(np.convolve(np.pad(d, k, mode="edge"), ker, mode="valid"))
        return out

    gap = np.maximum.reduce([np.diff(u), along(right), along(left)])
    lines = math.ceil(float(gap.sum()) / params.spacing_m - 1e-9) + 1
    # Where those lines fall: evenly in the worst-side distance along the reach.
    at = np.linspace(0.0, float(gap.sum()), lines)
    cum = np.concatenate([[0.0], np.cumsum(gap)])
    return float(np.interp(at, cum, free).sum()) + length


def zcover_bound_m(frame: ReachFrame, angle_deg: float) -> float:
    u = [st.u_m for st in frame.stations]
    # The zig-zag starts and ends at the bank, up to a river's width short of the reach's ends.
    length = max(0.0, (u[-1] - u[0]) - frame.width_m) if len(u) > 1 else 0.0
    return float(length / math.cos(math.radians(angle_deg)))


def bound_m(pattern: str, frame: ReachFrame, params: PlanParams) -> float:
    """The pattern's own lower bound of path length on this frame (metres); ``return`` plans
    of T-Cover and Z-Cover add the reach's length (L-Cover's parity already has it)."""
    if pattern == "lcover":
        return lcover_bound_m(frame, params)
    u = [st.u_m for st in frame.stations]
    back = (u[-1] - u[0]) if params.end_behaviour == "return" and len(u) > 1 else 0.0
    if pattern == "tcover":
        return tcover_bound_m(frame, params) + back
    if pattern == "zcover":
        return zcover_bound_m(frame, params.z_theta0_deg) + back
    if pattern == "zcover-fixed":
        return zcover_bound_m(frame, params.z_fixed_deg) + back
    raise ValueError(pattern)


def _lane_speeds(frame: ReachFrame, current: Current, k: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Per station, the slowest and fastest current along its downstream direction on its free chord."""
    from missions.planner.current import StillWater

    n = len(frame.stations)
    if isinstance(current, StillWater):
        return np.zeros(n), np.zeros(n)
    pts, owner = [], []
    for i, st in enumerate(frame.stations):
        for a, b in st.intervals:
            for t in np.linspace(a, b, k):
                pts.append(st.point(float(t)))
                owner.append(i)
    own = np.asarray(owner)
    v = current.at(np.asarray(pts, float))
    nrm = np.asarray([st.normal for st in frame.stations], float)
    tang = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    along = (v * tang[own]).sum(axis=1)
    lo = np.full(n, np.inf)
    hi = np.full(n, -np.inf)
    np.minimum.at(lo, own, along)
    np.maximum.at(hi, own, along)
    return lo, hi


def time_bound_s(pattern: str, frame: ReachFrame, params: PlanParams, current: Current, boat: BoatModel) -> float:
    """A lower bound of the survey's time under the current (turns and accelerations left out).

    L-Cover: each station's crossings, (c + 1)/2 of them downstream for ``far_end`` (c/2 for
    ``return``), the rest upstream; downstream ones in the fastest water of the chord, at
    min(WP_SPEED, V + c_max), upstream ones in the slowest, at min(WP_SPEED, V − c_min), c
    the current along the reach (v_s → far end; negative where it flows towards v_s).
    Other patterns: their length bound at the fastest ground speed anywhere.
    """
    lo, hi = _lane_speeds(frame, current)
    v = boat.boat_speed_mps
    cap = boat.wp_speed_mps if boat.wp_speed_mps is not None else math.inf
    if pattern != "lcover":
        g = min(cap, v + float(np.abs(np.concatenate([lo, hi])).max(initial=0.0)))
        return bound_m(pattern, frame, params) / g
    c, w = lcover_crossings(frame, params)
    down = (c + 1) // 2 if params.end_behaviour != "return" else c // 2
    up = c - down
    g_down = np.minimum(cap, v + hi)
    g_up = np.minimum(cap, np.maximum(v - lo, 1e-3))
    g_down = np.maximum(g_down, 1e-3)
    return float((w * (down / g_down + up / g_up)).sum())


def lane_assignment_s(frame: ReachFrame, params: PlanParams, current: Current, boat: BoatModel,
                      passes: np.ndarray | None = None) -> tuple[float, float]:
    """(best, alternating): the lanes' time under the current with each station's crossings
    sent the best way and the current-blind way, turns left out (docs/planner.md, "Planning for time").

    At each station the pattern's lanes are fixed by coverage: c_i crossings (bounds' parity),
    the n passes spread evenly over the free chord as the pattern lays them and, for an even n,
    a transit the path may put anywhere (here in the chord's fastest water, downstream). Of the
    crossings (c_i − 1)/2 go upstream (``far_end``; c_i/2 for ``return``). *Best*: the upstream
    ones in the lanes with the slowest current, the rest downstream; *alternating*: lanes
    downstream and upstream in turn from the right bank, as a snake flies them blind. Lanes run
    along the river, so each goes at min(WP_SPEED, V ± a), a the current along the reach there.
    ``passes``: each station's pass count (default its own, FewestPasses; a plan's sections'
    counts give that plan's lane set).
    """
    s = params.spacing_m
    e0 = max(0.0, s / 2.0 - params.margin_m - INSET_M - params.tolerance_m)
    obj = FewestPasses(s, params.margin_m)
    w = station_weights(np.asarray([st.u_m for st in frame.stations], float))
    v = boat.boat_speed_mps
    cap = boat.wp_speed_mps if boat.wp_speed_mps is not None else math.inf
    pts, owner, counts = [], [], []
    for i, st in enumerate(frame.stations):
        n = obj.passes(st) if passes is None else int(passes[i])
        f = st.free_length_m
        e = min(e0, f / 2.0)
        pos = [f / 2.0] if n == 1 else [e + k * (f - 2 * e) / (n - 1) for k in range(n)]
        counts.append(n)
        for p in pos:
            pts.append(st.at_free_coordinate(p))
            owner.append(i)
        for t in np.linspace(0.0, f, 9):  # where an even count's transit may go
            pts.append(st.at_free_coordinate(float(t)))
            owner.append(-1 - i)
    xy = np.asarray(pts, float)
    own = np.asarray(owner)
    nrm = np.asarray([st.normal for st in frame.stations], float)
    tang = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    a = (current.at(xy) * tang[np.where(own >= 0, own, -1 - own)]).sum(axis=1)
    g_down = np.maximum(np.minimum(cap, v + a), 1e-3)
    g_up = np.maximum(np.minimum(cap, v - a), 1e-3)
    best = alt = 0.0
    ret = params.end_behaviour == "return"
    for i, n in enumerate(counts):
        lanes = np.flatnonzero(own == i)
        down, up = 1.0 / g_down[lanes], 1.0 / g_up[lanes]
        spare = np.flatnonzero(own == -1 - i)
        # Alternating from the right bank: lane 0 downstream (a snake ends on the far side of odd n).
        is_up = np.arange(n) % 2 == 1
        t_alt = float(np.where(is_up, up, down).sum())
        # Best: the slowest-current lanes upstream, as many as the parity leaves.
        k = n + (1 if (n % 2 == 0) != ret else 0)  # crossings: n, or n + 1 with a transit
        n_up = k // 2 if ret else (k - 1) // 2
        extra = k - n  # 0 or 1: a transit, downstream in the fastest water (or upstream in the slowest)
        fast = float((1.0 / g_down[spare]).min())
        slow = float((1.0 / g_up[spare]).min())
        order = np.argsort(up - down)  # the lanes upstream costs least extra in
        lanes_up = n_up - (extra if ret else 0)  # ``return``: its transit goes upstream, in the slowest water
        t_best = float(down.sum() + (up - down)[order[: max(0, min(lanes_up, n))]].sum())
        if extra:
            t_alt += slow if ret else fast
            t_best += slow if ret else fast
        best += w[i] * t_best
        alt += w[i] * t_alt
    return best, alt
