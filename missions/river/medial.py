"""The medial axis of a water polygon as a graph, and paths through the water.

The Voronoi diagram of points sampled densely along the banks has its interior
edges on the medial axis; shortest paths in that graph run mid-channel, round
islands and past side arms. The diagram is built as the dual of the Delaunay
triangulation (:func:`voronoi_edges`), O(n log n) in the samples: GEOS's own
Voronoi diagram clips every cell to a frame in one overlay, which grew as n² on
thin shapes (4,900 samples of a 60 km triangle: 5 s; a 21,000-sample polar
sliver: minutes), while its Delaunay triangulation takes 0.1 s. From such a path we get a reach's centreline (the
planners' along-river coordinate) and, pulled taut, the shortest distance
*through the water* between two points (the return-path metric).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPoint, Polygon

from missions.river.geo import FloatArray

IntArray = np.ndarray


def typical_width_m(poly: Polygon) -> float:
    """A width estimate, 2 × area / perimeter (exact for a long strip, low with islands)."""
    return float(2.0 * poly.area / max(poly.length, 1e-9))


def medial_spacing_m(poly: Polygon) -> float:
    """How finely :meth:`MedialGraph.build` samples the outline by default: a quarter width, 0.5-25 m."""
    return min(25.0, max(0.5, typical_width_m(poly) / 4.0))


def voronoi_edges(pts: FloatArray) -> np.ndarray:
    """The finite edges of the Voronoi diagram of distinct points, as an array of LineStrings.

    Each edge joins the circumcentres of two Delaunay triangles that share a side
    (the rays of the hull's sides are left out: they leave the points' hull, so no
    water polygon sampled at these points contains them). Zero-length edges (four
    points on a circle) are left out, as GEOS's diagram leaves them out.
    """
    tris = shapely.get_parts(shapely.delaunay_triangles(MultiPoint(pts)))
    if len(tris) == 0:
        return np.zeros(0, dtype=object)
    corners = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3, :]
    a, b, c = corners[:, 0, :], corners[:, 1, :], corners[:, 2, :]
    # Circumcentres relative to the first corner (keeps the digits of far-off frames).
    bx, by = (b - a).T
    cx, cy = (c - a).T
    d = 2.0 * (bx * cy - by * cx)
    bb, cc = bx * bx + by * by, cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        centres = a + np.stack([(cy * bb - by * cc) / d, (bx * cc - cx * bb) / d], axis=1)
    # Triangles sharing a side: the side's two corner ids, sorted, as one key.
    _, ids = np.unique(corners.reshape(-1, 2), axis=0, return_inverse=True)
    ids = ids.reshape(-1, 3)
    sides = np.concatenate([ids[:, [0, 1]], ids[:, [1, 2]], ids[:, [2, 0]]])
    sides.sort(axis=1)
    key = sides[:, 0].astype(np.int64) * (int(ids.max()) + 1) + sides[:, 1]
    tri_of = np.tile(np.arange(len(ids)), 3)
    order = np.argsort(key, kind="stable")
    key, tri_of = key[order], tri_of[order]
    shared = np.nonzero(key[1:] == key[:-1])[0]
    p, q = centres[tri_of[shared]], centres[tri_of[shared + 1]]
    keep = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q), axis=1) & np.any(p != q, axis=1)
    return np.asarray(shapely.linestrings(np.stack([p[keep], q[keep]], axis=1)))


@dataclass(frozen=True)
class MedialGraph:
    """Nodes (x, y) and undirected weighted edges on the medial axis of a polygon."""

    nodes: FloatArray
    indptr: IntArray
    neighbours: IntArray
    weights: FloatArray

    @classmethod
    def build(cls, poly: Polygon, spacing_m: float | None = None) -> MedialGraph:
        if spacing_m is None:
            spacing_m = medial_spacing_m(poly)
        dense = shapely.segmentize(poly, spacing_m)
        pts = shapely.get_coordinates(dense.boundary)
        pts = np.unique(np.round(pts, 3), axis=0)
        lines = voronoi_edges(pts)
        shapely.prepare(poly)
        inside = shapely.contains_properly(poly, lines)
        lines = lines[inside]
        if len(lines) == 0:
            return cls(np.zeros((0, 2)), np.zeros(1, int), np.zeros(0, int), np.zeros(0))
        coords = shapely.get_coordinates(lines).reshape(-1, 2, 2)
        flat = np.round(coords.reshape(-1, 2), 4)
        nodes, inverse = np.unique(flat, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1, 2)
        a, b = inverse[:, 0], inverse[:, 1]
        w = np.hypot(*(coords[:, 0, :] - coords[:, 1, :]).T)
        src = np.concatenate([a, b])
        dst = np.concatenate([b, a])
        ww = np.concatenate([w, w])
        order = np.argsort(src, kind="stable")
        indptr = np.zeros(len(nodes) + 1, int)
        np.add.at(indptr, src + 1, 1)
        return cls(nodes.astype(float), np.cumsum(indptr), dst[order], ww[order])

    def nearest(self, xy: tuple[float, float]) -> int:
        d = np.hypot(self.nodes[:, 0] - xy[0], self.nodes[:, 1] - xy[1])
        return int(np.argmin(d))

    def dijkstra(self, source: int) -> tuple[FloatArray, IntArray]:
        """Distances from ``source`` (inf where unreachable) and predecessors."""
        n = len(self.nodes)
        dist = np.full(n, np.inf)
        prev = np.full(n, -1, int)
        dist[source] = 0.0
        heap: list[tuple[float, int]] = [(0.0, source)]
        indptr, nb, wt = self.indptr.tolist(), self.neighbours.tolist(), self.weights.tolist()
        dl = dist.tolist()
        pl = prev.tolist()
        while heap:
            d, u = heapq.heappop(heap)
            if d > dl[u]:
                continue
            for k in range(indptr[u], indptr[u + 1]):
                v = nb[k]
                nd = d + wt[k]
                if nd < dl[v]:
                    dl[v] = nd
                    pl[v] = u
                    heapq.heappush(heap, (nd, v))
        return np.asarray(dl), np.asarray(pl, int)

    def path(self, a: tuple[float, float], b: tuple[float, float]) -> FloatArray:
        """Node coordinates of the shortest graph path from near ``a`` to near ``b``.

        If the node nearest ``b`` cannot be reached (the graph breaks at a
        passage narrower than the sampling), the path ends at the reachable node
        nearest ``b``.
        """
        if len(self.nodes) == 0:
            return np.asarray([a, b], float)
        s = self.nearest(a)
        dist, prev = self.dijkstra(s)
        reach = np.isfinite(dist)
        d_b = np.hypot(self.nodes[:, 0] - b[0], self.nodes[:, 1] - b[1])
        d_b[~reach] = np.inf
        t = int(np.argmin(d_b))
        seq = [t]
        while seq[-1] != s:
            seq.append(int(prev[seq[-1]]))
        return np.asarray(self.nodes[np.asarray(seq[::-1])], float)

    def diameter_ends(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The two ends of (approximately) the longest shortest path: a reach's ends."""
        deg = np.diff(self.indptr)
        start = int(np.argmax(deg > 0))
        d0, _ = self.dijkstra(start)
        d0[~np.isfinite(d0)] = -1.0
        a = int(np.argmax(d0))
        d1, _ = self.dijkstra(a)
        d1[~np.isfinite(d1)] = -1.0
        b = int(np.argmax(d1))
        pa, pb = self.nodes[a], self.nodes[b]
        return (float(pa[0]), float(pa[1])), (float(pb[0]), float(pb[1]))


def pull_taut(poly: Polygon, pts: FloatArray, window: int = 96) -> FloatArray:
    """Shorten a polyline inside ``poly`` by skipping vertices while the shortcut stays inside."""
    if len(pts) <= 2:
        return pts
    shapely.prepare(poly)
    out = [pts[0]]
    i = 0
    n = len(pts)
    while i < n - 1:
        js = np.arange(i + 2, min(n, i + window + 1))
        best = i + 1
        if len(js):
            segs = shapely.linestrings(
                np.stack([np.repeat(pts[i : i + 1], len(js), axis=0), pts[js]], axis=1)
            )
            ok = shapely.covers(poly, segs)
            if ok.any():
                best = int(js[np.nonzero(ok)[0][-1]])
        out.append(pts[best])
        i = best
    return np.asarray(out)


def water_distance_m(
    poly: Polygon, a: tuple[float, float], b: tuple[float, float], graph: MedialGraph | None = None
) -> float:
    """Length of a short path from ``a`` to ``b`` through ``poly`` (an upper bound, taut)."""
    if shapely.covers(poly, LineString([a, b])):
        return float(np.hypot(a[0] - b[0], a[1] - b[1]))
    g = graph if graph is not None else MedialGraph.build(poly)
    mid = g.path(a, b)
    pts = np.vstack([np.asarray([a]), mid, np.asarray([b])])
    taut = pull_taut(poly, pts)
    return float(np.sum(np.hypot(*np.diff(taut, axis=0).T)))
