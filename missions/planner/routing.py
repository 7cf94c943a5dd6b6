"""Keep every leg in the free water: check legs, route the illegal ones round land.

A leg is legal when the water minus the margin (``free_check``) covers it. The
planner proposes points in a slightly smaller region (``free``, INSET_M inside),
so routes along its boundary are legal with room to spare. Illegal legs are
replaced by the shortest path in a visibility graph of the reflex corners of
``free`` within a window round the leg, widened until the ends connect.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon, box
from shapely.geometry.polygon import orient

from missions.errors import PlanningError
from missions.river.geo import FloatArray

XY = tuple[float, float]
#: Visibility-graph size cap per routing window (pairs grow with its square).
MAX_NODES = 160


class Router:
    def __init__(self, free: Polygon, free_check: Polygon) -> None:
        # Simplifying by less than the inset keeps the routing region inside the
        # legal one and drops the many reflex vertices of buffered arcs.
        self.free = free.simplify(0.3, preserve_topology=True)
        self.check = free_check
        shapely.prepare(self.check)
        shapely.prepare(self.free)
        self.routed = 0
        self._visible = _Visibility(self.check)

    def legal_legs(self, pts: FloatArray) -> np.ndarray:
        """Boolean per leg of the polyline ``pts`` (N points → N−1 legs)."""
        if len(pts) < 2:
            return np.zeros(0, bool)
        segs = shapely.linestrings(np.stack([pts[:-1], pts[1:]], axis=1))
        same = np.all(pts[:-1] == pts[1:], axis=1)
        ok = np.asarray(shapely.covers(self.check, segs), bool)
        if same.any():
            ok[same] = shapely.covers(self.check, shapely.points(pts[:-1][same]))
        return ok

    def route(self, a: XY, b: XY) -> FloatArray:
        """A legal polyline from ``a`` to ``b`` (both in the free water)."""
        if shapely.covers(self.check, LineString([a, b])):
            return np.asarray([a, b], float)
        d = float(np.hypot(a[0] - b[0], a[1] - b[1]))
        pad = max(15.0, 0.25 * d)
        x0, x1 = min(a[0], b[0]), max(a[0], b[0])
        y0, y1 = min(a[1], b[1]), max(a[1], b[1])
        full = self.free.bounds
        for attempt in range(8):
            win = box(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
            path = self._route_in(a, b, win, MAX_NODES * (1, 3, 6, 6, 8, 8, 8, 8)[attempt])
            if path is not None:
                self.routed += 1
                return path
            if win.contains(box(*full)):
                break
            pad *= 2.0
        raise PlanningError(f"no path through the free water from local {a} to {b}")

    def _route_in(self, a: XY, b: XY, win: Polygon, max_nodes: int) -> FloatArray | None:
        region = self.free.intersection(win)
        pa, pb = Point(a), Point(b)
        comp = None
        for part in shapely.get_parts(region):
            if isinstance(part, Polygon) and part.distance(pa) < 1.0 and part.distance(pb) < 1.0:
                comp = part
                break
        if comp is None:
            return None
        nodes = [np.asarray(a), np.asarray(b)]
        for ring in shapely.get_rings(orient(comp, 1.0)):
            xy = shapely.get_coordinates(ring)[:-1]
            if len(xy) < 3:
                continue
            prev = np.roll(xy, 1, axis=0)
            nxt = np.roll(xy, -1, axis=0)
            cross = (xy[:, 0] - prev[:, 0]) * (nxt[:, 1] - xy[:, 1]) - (xy[:, 1] - prev[:, 1]) * (nxt[:, 0] - xy[:, 0])
            nodes.extend(xy[cross < -1e-9])
        pts = np.asarray(nodes, float)
        if len(pts) > max_nodes:
            # Keep the corners nearest the straight leg: a detour bends round those.
            seg = LineString([a, b])
            dist = shapely.distance(seg, shapely.points(pts[2:]))
            pts = np.vstack([pts[:2], pts[2:][np.argsort(dist)[: max_nodes - 2]]])
        # Edges are tested against the whole legal region (prepared once), not its part
        # in ``win``: every node lies in ``win`` (a convex box), so an edge between two
        # lies in it too, and the answer is the same.
        return _lazy_shortest_path(pts, self._visible)

    def legal_runs(self, runs: list[FloatArray]) -> list[np.ndarray]:
        """:meth:`legal_legs` for many polylines in one vectorised check."""
        legs = [np.stack([r[:-1], r[1:]], axis=1) for r in runs if len(r) >= 2]
        if not legs:
            return [np.zeros(0, bool) for _ in runs]
        ok_all = self.legal_legs_array(np.concatenate(legs))
        out, k = [], 0
        for r in runs:
            n = max(len(r) - 1, 0)
            out.append(ok_all[k : k + n])
            k += n
        return out

    def legal_legs_array(self, legs: FloatArray) -> np.ndarray:
        segs = shapely.linestrings(legs)
        ok = np.asarray(shapely.covers(self.check, segs), bool)
        same = np.all(legs[:, 0] == legs[:, 1], axis=1)
        if same.any():
            ok[same] = shapely.covers(self.check, shapely.points(legs[same, 0]))
        return ok

    def legalise(self, pts: FloatArray, ok: np.ndarray | None = None) -> tuple[FloatArray, np.ndarray]:
        """Route every illegal leg; returns points and, per point, whether it was inserted."""
        if ok is None:
            ok = self.legal_legs(pts)
        if ok.all():
            return pts, np.zeros(len(pts), bool)
        out = [pts[0]]
        inserted = [False]
        for k in range(len(pts) - 1):
            if not ok[k]:
                path = self.route((float(pts[k, 0]), float(pts[k, 1])), (float(pts[k + 1, 0]), float(pts[k + 1, 1])))
                for q in path[1:-1]:
                    out.append(q)
                    inserted.append(True)
            out.append(pts[k + 1])
            inserted.append(False)
        return np.asarray(out), np.asarray(inserted, bool)

    def simplify(self, pts: FloatArray, tol_m: float, band: tuple[float, float] = (-1.0, 1.0)) -> FloatArray:
        """Fewest waypoints whose straight legs stay within ``tol_m`` of the line ``pts``, legs legal.

        :func:`straddle_fit` first: waypoints may sit off the line, so on a bend the legs
        stray either side of it, not only inwards (Douglas–Peucker keeps its points on the
        line, so every leg cuts one way by up to the tolerance). ``band``: how far right
        and left of the line (along its left normal, fractions of ``tol_m``) legs may stray.
        If any of its legs is illegal, the run falls back to :meth:`simplify_on_line`.
        """
        if len(pts) <= 2 or tol_m <= 0:
            return pts
        if band[1] - band[0] < 1.0:  # no more room than Douglas–Peucker's one-sided cut
            return self.simplify_on_line(pts, tol_m)
        band = (band[0] * tol_m, band[1] * tol_m)
        q = straddle_fit(pts, band, None)  # legs checked once, then leg by leg only if needed
        if self.legal_legs(q).all():
            return q
        q = straddle_fit(pts, band, self.legal_legs_array)
        if self.legal_legs(q).all():
            return q
        return self.simplify_on_line(pts, tol_m)

    def simplify_on_line(self, pts: FloatArray, tol_m: float) -> FloatArray:
        """Douglas–Peucker within ``tol_m``; a shortcut that is illegal is split again.

        An illegal leg between kept points is split at its point farthest from it
        (Douglas–Peucker's own rule, ignoring the tolerance) until every leg is
        legal or joins neighbouring points: a pass along the bank keeps the few
        points the bank needs, not every station's (the legs of ``pts`` are legal).
        """
        if len(pts) <= 2 or tol_m <= 0:
            return pts
        keep = np.zeros(len(pts), bool)
        keep[_dp_indices(pts, tol_m)] = True
        while True:
            idx = np.nonzero(keep)[0]
            ok = self.legal_legs(pts[idx])
            bad = np.nonzero(~ok & (np.diff(idx) > 1))[0]
            if len(bad) == 0:
                return np.asarray(pts[idx], float)
            for k in bad:
                keep[_farthest(pts, int(idx[k]), int(idx[k + 1]))] = True


#: Offsets across the line tried for each waypoint (straddle_fit), from −tol to +tol.
STRADDLE_OFFSETS = 7
#: Points looked ahead at least (and 1.5 × the last leg's); doubled while the farthest
#: reachable one is the last looked at.
STRADDLE_WINDOW = 16


def straddle_fit(pts: FloatArray, band: tuple[float, float],
                 legal: Callable[[FloatArray], np.ndarray] | None) -> FloatArray:
    """Greedy fewest-leg fit: each leg reaches as far along the line as it can within ``band``.

    ``band`` = (lo, hi): how far the legs may be from the line, along its left normal
    (lo ≤ 0 ≤ hi). From the current waypoint, the next one is the farthest point of
    the line — moved across it by one of STRADDLE_OFFSETS offsets in [lo, hi] — such
    that every point of the line in between is within the band of the leg (and lies
    along it); among the offsets that reach as far, the one nearest the line (taking
    the outside of each bend instead zigzags on a straight, wobbly line: 482 against
    325°/km on a ragged grid strip, for 5 % fewer waypoints). A leg that ``legal`` (legs (k, 2, 2) → bool per leg) refuses
    is replaced by the farthest legal one; none legal: the next point of the line
    (``legal`` None: every leg is taken as legal).
    The ends stay where they are.
    """
    n = len(pts)
    d = np.gradient(pts, axis=0)
    d /= np.maximum(np.hypot(*d.T), 1e-12)[:, None]
    nrm = np.column_stack([-d[:, 1], d[:, 0]])
    lo, hi = band
    tol_m = max(-lo, hi)
    offs = np.unique(np.append(np.linspace(lo, hi, STRADDLE_OFFSETS), 0.0))  # the line itself too
    far = np.abs(offs)
    on_line = int(np.argmin(far))
    # Every candidate waypoint at once: each point moved across the line by each offset.
    cands = pts[:, None, :] + offs[None, :, None] * nrm[:, None, :]
    cands[-1] = pts[-1]  # the end stays put
    before = np.zeros((0, 0), bool)  # before[j, m]: point m of a window lies before its candidate j
    out = [pts[0]]
    i, cur = 0, np.asarray(pts[0], float)
    reach = 0
    while i < n - 1:
        win = max(STRADDLE_WINDOW, reach + reach // 2 + 2)  # the last leg's reach and some
        while True:
            j1 = min(i + win, n - 1)
            w = j1 - i  # candidates i + 1 … j1
            if len(before) < w:
                before = np.tri(max(w, 2 * len(before)), k=-1, dtype=bool)
            cand = cands[i + 1 : j1 + 1]
            seg = cand - cur
            s0, s1 = seg[..., 0, None], seg[..., 1, None]
            L = np.maximum(np.hypot(seg[..., 0], seg[..., 1]), 1e-12)[..., None]
            rel = pts[i + 1 : j1] - cur  # points that may lie between
            r0, r1 = rel[:, 0], rel[:, 1]
            cross = (s0 * r1 - s1 * r0) / L
            along = (s0 * r0 + s1 * r1) / L
            # The line's points lie left of a leg by `cross`: the leg is `-cross` to their left.
            bad = (cross > -lo) | (cross < -hi) | (along < -tol_m) | (along > L + tol_m)
            bad &= before[:w, None, : w - 1]
            ok = ~bad.any(axis=2)
            if j1 == n - 1:
                ok[-1, :] = ok[-1, on_line]
            rows = np.nonzero(ok.any(axis=1))[0]
            if len(rows) and rows[-1] == w - 1 and j1 < n - 1 and win < n:
                win *= 2
                continue
            break
        pick: FloatArray | None = None
        jn = i + 1
        if len(rows):
            # Farthest first; at each reach, the waypoint nearest the line first (the
            # least zigzag: on a straight, wobbly line the legs stay straight).
            r = int(rows[-1])
            first = cand[r, int(np.argmin(np.where(ok[r], far, np.inf)))]
            if legal is None or legal(np.stack([cur, first])[None]).all():
                pick, jn = first, i + 1 + r
            else:
                rr, kk = np.nonzero(ok)
                order = np.lexsort((far[kk], -rr))
                rr, kk = rr[order], kk[order]
                legs = np.stack([np.broadcast_to(cur, (len(rr), 2)), cand[rr, kk]], axis=1)
                fine = np.nonzero(legal(legs))[0]
                if len(fine):
                    pick, jn = cand[rr[fine[0]], kk[fine[0]]], i + 1 + int(rr[fine[0]])
        if pick is None:
            pick = np.asarray(pts[i + 1], float)
        out.append(pick)
        reach = jn - i
        i, cur = jn, pick
    return np.asarray(out, float)


def _farthest(pts: FloatArray, i: int, j: int) -> int:
    """Index of the point strictly between i and j farthest from the chord pts[i]–pts[j]."""
    return _farthest_and_distance(pts, i, j)[0]


def _farthest_and_distance(pts: FloatArray, i: int, j: int) -> tuple[int, float]:
    """:func:`_farthest` and that point's distance from the chord."""
    a, seg = pts[i], pts[j] - pts[i]
    mid = pts[i + 1 : j]
    L = float(np.hypot(*seg))
    if L < 1e-12:
        dist = np.hypot(*(mid - a).T)
    else:
        dist = np.abs(seg[0] * (mid[:, 1] - a[1]) - seg[1] * (mid[:, 0] - a[0])) / L
    k = int(np.argmax(dist))
    return i + 1 + k, float(dist[k])


class _Visibility:
    """Whether ``check`` covers segments, screened by sample points before ``covers``.

    Most segments of a visibility graph cross land; a point of one outside a region
    a hair larger than ``check`` proves it, for a fraction of the cost of ``covers``
    (Vistula L-Cover: of 380,000 segments, 27,000 are left for ``covers``).
    """

    def __init__(self, check: shapely.Geometry) -> None:
        self.check = check
        shapely.prepare(check)
        # A point outside it is outside ``check`` by far more than float rounding.
        self._grown = check.buffer(GROWN_M, quad_segs=1, join_style="mitre")
        shapely.prepare(self._grown)

    def covers(self, p: FloatArray, q: FloatArray) -> np.ndarray:
        """For each point of ``q`` (k, 2): whether ``check`` covers the segment from ``p`` to it."""
        ok = np.zeros(len(q), bool)
        d = p - q
        mid = q + 0.5 * d  # the middle first: it finds most of the segments across land
        live = np.nonzero(shapely.intersects_xy(self._grown, mid[:, 0], mid[:, 1]))[0]
        for fr in SAMPLES:
            if len(live) == 0:
                return ok
            s = (q[live][:, None, :] + fr[None, :, None] * d[live][:, None, :]).reshape(-1, 2)
            live = live[shapely.intersects_xy(self._grown, s[:, 0], s[:, 1]).reshape(len(live), -1).all(axis=1)]
        if len(live) == 0:
            return ok
        segs = shapely.linestrings(np.stack([np.broadcast_to(p, (len(live), 2)), q[live]], axis=1))
        ok[live] = shapely.covers(self.check, segs)
        return ok


#: How much larger than the legal region the sample test's region is (m), and the
#: points along a segment tested against it (fractions from its far end) before ``covers``.
GROWN_M = 1e-4
SAMPLES = (np.asarray([0.25, 0.75]), np.asarray([0.125, 0.375, 0.625, 0.875]))  # after the middle


def _lazy_shortest_path(pts: FloatArray, visible: _Visibility) -> FloatArray | None:
    """A* from node 0 to node 1 over the visibility graph of ``pts`` inside the legal region.

    Edges are tested only out of the nodes A* expands (one vectorised ``covers``
    per expansion), not for all n² pairs: on the Vistula that cut routing from
    ~50 s to a few. ``visible``: the legality test (:class:`_Visibility`) of the legal region.
    """
    n = len(pts)
    goal = pts[1]
    h = np.hypot(*(pts - goal).T)
    hl = h.tolist()
    dist = np.full(n, np.inf)
    prev_i = np.full(n, -1)
    done = np.zeros(n, bool)
    dist[0] = 0.0
    heap = [(float(h[0]), 0)]
    while heap:
        _, u = heapq.heappop(heap)
        if done[u]:
            continue
        done[u] = True
        if u == 1:
            break
        w = np.hypot(*(pts - pts[u]).T)
        cand = np.nonzero((dist[u] + w < dist) & ~done)[0]
        if len(cand) == 0:
            continue
        w = w[cand]
        ok = visible.covers(pts[u], pts[cand])
        du = float(dist[u])
        for v, ww in zip(cand[ok].tolist(), w[ok].tolist(), strict=True):
            nd = du + ww
            if nd < dist[v]:
                dist[v] = nd
                prev_i[v] = u
                heapq.heappush(heap, (nd + hl[v], v))
    if not np.isfinite(dist[1]):
        return None
    seq = [1]
    while seq[-1] != 0:
        seq.append(int(prev_i[seq[-1]]))
    return np.asarray(pts[np.asarray(seq[::-1])], float)


def _dp_indices(pts: FloatArray, tol: float) -> np.ndarray:
    """Indices kept by Douglas–Peucker (iterative, vectorised distance)."""
    n = len(pts)
    keep = np.zeros(n, bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        m, dist = _farthest_and_distance(pts, i, j)
        if dist > tol:
            keep[m] = True
            stack.append((i, m))
            stack.append((m, j))
    return np.nonzero(keep)[0]
