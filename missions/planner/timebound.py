"""A lower bound of the time of any L-Cover plan under the current (docs/planner.md, "How fast
any L-Cover plan can be").

L-Cover's lanes run along the river, each covering the spacing s of a cross-section's chord
(its footprint). At a station i with free chord F_i the lanes must cover the reach FewestPasses
counts, F_i plus r = INSET_M + min(margin, s/2) beyond each end of the free water: n' ≥ n_i
lanes (n_i the fewest), and with the lanes sorted across the chord, the k-th of n' lies in
[F + r − s/2 − (n' − k)·s, s/2 − r + (k − 1)·s] (clipped to the chord; beside islands anywhere
on it). A path from v_s to the far end crosses every station once more downriver than upriver
(``return``: as often each way), so of its n' + e crossings (e ∈ {0, 1}: a transit for the
parity; more crossings only add) U = (n' + e − d)/2 go upriver, d = 1 (``far_end``) or 0.

Each crossing covers the band of the centreline that is the station's share w_i (half the gap
to each neighbour), as long there as the chord's points at that place go between the
neighbouring stations (the inner bank of a bend is shorter; never counted longer than w_i),
and it goes along the river at most at min(WP_SPEED, V + a) downriver and min(WP_SPEED, V − a)
upriver, a the current along the reach where it crosses (crabbing only loses along-river
speed). So the station takes at least the cheapest assignment: every lane downriver at the best
place of its range, the U cheapest upriver instead, and the transit either way at the best place
on the chord; over n' = n_i, n_i + 1, … until even the lanes' best places anywhere cost more.
Turns, ramps, transits beyond the parity's and gap fill are counted at zero.

What it assumes: every station covered whole (the 99 % target leaves 1 % that need not be),
the current sampled on 33 points across each chord, and the stations' own discretisation
(Δw): a bound of the pattern on this frame, as the length bounds are.
"""

from __future__ import annotations

import math

import numpy as np

from missions.planner.base import PlanParams
from missions.planner.bounds import station_weights
from missions.planner.current import Current
from missions.planner.frame import INSET_M, ReachFrame
from missions.planner.lanes import SLACK_PASSES, FewestPasses
from missions.planner.timing import BoatModel

#: Points across each chord the current and the lanes' length are sampled at.
CHORD_SAMPLES = 33


def _chord_samples(frame: ReachFrame) -> tuple[np.ndarray, np.ndarray]:
    """(stations × samples free coordinates, stations × samples × 2 points)."""
    q = np.linspace(0.0, 1.0, CHORD_SAMPLES)
    x = np.asarray([st.free_length_m * q for st in frame.stations], float)
    pts = np.asarray([[st.at_free_coordinate(float(f)) for f in row] for st, row in zip(frame.stations, x, strict=True)],
                     float)
    return x, pts


def _length_factor(pts: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Stations × samples: how long the band is at each place across the chord over w_i (≤ 1)."""
    if len(pts) < 2:
        return np.ones(pts.shape[:2])
    step = np.hypot(*np.moveaxis(np.diff(pts, axis=0), -1, 0))  # (stations − 1) × samples
    half = np.zeros(pts.shape[:2])
    half[1:] += 0.5 * step
    half[:-1] += 0.5 * step
    out: np.ndarray = np.minimum(1.0, half / np.maximum(w[:, None], 1e-9))
    return out


def _best_in(lo: np.ndarray, hi: np.ndarray, x: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Per lane, the least of ``cost`` (sampled at ``x``) over [lo, hi]."""
    ends = np.minimum(np.interp(lo, x, cost), np.interp(hi, x, cost))
    inside = (x[None, :] >= lo[:, None]) & (x[None, :] <= hi[:, None])
    mid = np.where(inside, cost[None, :], np.inf).min(axis=1)
    out: np.ndarray = np.minimum(ends, mid)
    return out


def _ranges(count: int, channels: list[tuple[float, float]], pad: float, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Where ``count`` lanes covering every channel (offset, free length) may lie across the chord:
    per channel its fewest, the k-th of them in [f + r − s/2 − (n − k)·s, s/2 − r + (k − 1)·s] of
    it; one channel: all ``count`` so; beside islands the lanes beyond the channels' own anywhere."""
    los, his = [], []
    for o, f in channels:
        n = count if len(channels) == 1 else max(1, math.ceil((f + 2.0 * pad) / s - SLACK_PASSES))
        k = np.arange(1, n + 1, dtype=float)
        lo = np.clip(f + pad - s / 2.0 - (n - k) * s, 0.0, f)
        hi = np.clip(s / 2.0 - pad + (k - 1) * s, 0.0, f)
        los.append(o + np.minimum(lo, hi))
        his.append(o + np.maximum(lo, hi))
    lo_a, hi_a = np.concatenate(los), np.concatenate(his)
    spare = count - len(lo_a)
    if spare > 0:
        total = channels[-1][0] + channels[-1][1]
        lo_a = np.concatenate([lo_a, np.zeros(spare)])
        hi_a = np.concatenate([hi_a, np.full(spare, total)])
    return lo_a, hi_a


def fewest_lanes(channels: list[tuple[float, float]], pad: float, s: float, pooled: int) -> int:
    """The fewest lanes that cover every channel: the pattern's count, or beside islands each
    channel's own summed if that is more."""
    if len(channels) == 1:
        return pooled
    return max(pooled, sum(max(1, math.ceil((f + 2.0 * pad) / s - SLACK_PASSES)) for _, f in channels))


#: Lane counts tried at once (one batch of numpy work per station).
COUNT_BATCH = 16


def _batch_ranges(counts: np.ndarray, channels: list[tuple[float, float]], pad: float, s: float,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_ranges` of every count in ``counts`` (ascending, consecutive), one after the other."""
    if len(channels) > 1:
        parts = [_ranges(int(c), channels, pad, s) for c in counts]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    f = channels[0][1]
    c = np.repeat(counts, counts).astype(float)
    k = np.arange(len(c)) - np.repeat(np.cumsum(counts) - counts, counts) + 1.0
    lo = np.clip(f + pad - s / 2.0 - (c - k) * s, 0.0, f)
    hi = np.clip(s / 2.0 - pad + (k - 1) * s, 0.0, f)
    return np.minimum(lo, hi), np.maximum(lo, hi)


def _assign(dn: np.ndarray, upc: np.ndarray, spares: int, u_n: int, td: float, tu: float) -> float:
    """The least time of lanes (each at least ``dn`` downriver or ``upc`` upriver) and ``spares``
    crossings anywhere (td, tu), ``u_n`` of them all upriver."""
    cum = np.concatenate([[0.0], np.cumsum(np.sort(upc - dn))])
    u = np.arange(max(0, u_n - spares), min(len(dn), u_n) + 1)
    if not len(u):
        return math.inf
    cost = float(dn.sum()) + cum[u] + (u_n - u) * tu + (spares - u_n + u) * td
    return float(cost.min())


def _station_s(n: int, x: np.ndarray, down: np.ndarray, up: np.ndarray, channels: list[tuple[float, float]],
               pad: float, s: float, d: int) -> float:
    """Seconds per metre of centreline: the least any lanes covering this chord take (module doc).

    Beside islands the channels' own lanes are the same at every count (the rest go anywhere), so
    their times are found once."""
    td, tu = float(down.min()), float(up.min())
    best = math.inf
    count = n
    fixed: tuple[np.ndarray, np.ndarray] | None = None
    if len(channels) > 1:
        lo, hi = _ranges(0, channels, pad, s)
        fixed = (_best_in(lo, hi, x, down), _best_in(lo, hi, x, up))
    while True:
        counts = np.arange(count, count + COUNT_BATCH)
        if fixed is None:
            lo, hi = _batch_ranges(counts, channels, pad, s)
            dn_all, up_all = _best_in(lo, hi, x, down), _best_in(lo, hi, x, up)
        at = 0
        for c in counts.tolist():
            e = (d - c) % 2  # a transit for the parity
            u_n = (c + e - d) // 2
            if (c + e - u_n) * td + u_n * tu >= best - 1e-12:  # every crossing at the best place on the chord
                return best
            if fixed is None:
                dn, upc = dn_all[at : at + c], up_all[at : at + c]
                at += c
            else:
                dn, upc = fixed
            best = min(best, _assign(dn, upc, c + e - len(dn), u_n, td, tu))
        count += COUNT_BATCH


def lcover_time_lower_s(frame: ReachFrame, params: PlanParams, current: Current, boat: BoatModel) -> float:
    """The least time any L-Cover plan on this frame takes under the current, turns at zero (module doc)."""
    sts = frame.stations
    if not sts:
        return 0.0
    s = params.spacing_m
    pad = INSET_M + min(params.margin_m, s / 2.0)
    obj = FewestPasses(s, params.margin_m)
    w = station_weights(np.asarray([st.u_m for st in sts], float))
    x, pts = _chord_samples(frame)
    fac = _length_factor(pts, w)
    nrm = np.asarray([st.normal for st in sts], float)
    tang = np.column_stack([nrm[:, 1], -nrm[:, 0]])
    v = current.at(pts.reshape(-1, 2)).reshape(pts.shape)
    a = np.einsum("ijk,ik->ij", v, tang)
    cap = boat.wp_speed_mps if boat.wp_speed_mps is not None else math.inf
    speed = boat.boat_speed_mps
    g_down = np.maximum(np.minimum(cap, speed + a), 1e-3)
    g_up = np.maximum(np.minimum(cap, speed - a), 1e-3)
    d = 0 if params.end_behaviour == "return" else 1
    total = 0.0
    for i, st in enumerate(sts):
        if w[i] <= 0:
            continue
        off = np.concatenate([[0.0], np.cumsum([b - a for a, b in st.intervals])])
        channels = [(float(off[j]), float(off[j + 1] - off[j])) for j in range(len(st.intervals))]
        per = _station_s(fewest_lanes(channels, pad, s, obj.passes(st)), x[i], fac[i] / g_down[i], fac[i] / g_up[i],
                         channels, pad, s, d)
        total += w[i] * per
    return total
