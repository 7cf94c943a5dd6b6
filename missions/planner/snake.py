"""L-Cover's snake: sections' lanes joined across their boundaries (:class:`_Snake`, pairs of lanes
ending or starting in U-turns 2·R wide, :func:`uturn_layout`), and a lone section's lanes ordered for
the current (:func:`for_current`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from missions.geo import FloatArray
from missions.planner.base import (
    PlanParams,
    RunBuilder,
)
from missions.planner.frame import Station
from missions.planner.lanes import Layout, channel_counts, fit_pairs, lane_channels, section_layout
from missions.planner.sections import JOIN_RAMP_STATIONS, max_join_pairs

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
