"""The reach frame: centreline from v_s to the far end, and cross-sections along it.

Every pattern works on the same frame: stations every ``step_m`` along a smoothed
mid-channel centreline, each with its bank-to-bank chord and the intervals of
that chord inside the free water (water minus the safety margin, islands cut
out). "Directional banks": interval ends ordered by the chord's lateral
coordinate ``t`` (positive = left of the downriver direction from v_s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points

from missions.errors import BadInputError
from missions.river.geo import FloatArray
from missions.river.medial import MedialGraph, typical_width_m

XY = tuple[float, float]

#: Planned points keep this much (m) more than the margin from the banks, so that
#: float noise never puts a leg on the margin line itself.
INSET_M = 0.5


@dataclass(frozen=True)
class Station:
    u_m: float  # arc length along the centreline
    centre: XY
    normal: XY  # unit, pointing to the left bank
    intervals: tuple[tuple[float, float], ...]  # free-water t ranges, ascending (right → left)
    water_width_m: float  # bank-to-bank water along the chord (islands excluded)

    @cached_property  # read per pass and per station by the patterns
    def free_length_m(self) -> float:
        return sum(b - a for a, b in self.intervals)

    def point(self, t: float) -> XY:
        return (self.centre[0] + t * self.normal[0], self.centre[1] + t * self.normal[1])

    def at_free_coordinate(self, f: float) -> XY:
        """The point ``f`` metres into the free intervals, counted from the right bank."""
        for a, b in self.intervals:
            if f <= b - a:
                return self.point(a + max(0.0, f))
            f -= b - a
        return self.point(self.intervals[-1][1])


@dataclass
class ReachFrame:
    water: Polygon  # local metres
    free_check: Polygon  # water minus the margin: every leg must lie in it
    free: Polygon  # the part of the water the boat plans in (component of v_s, inset)
    centreline: LineString
    stations: list[Station]
    start: XY
    end: XY
    margin_m: float
    width_m: float  # typical width, 2·area/perimeter
    skipped: list[tuple[str, XY]]  # (what, where in local metres)
    graph: MedialGraph | None = None  # medial axis of the water (reused for return distances)
    resolution_m: float | None = None  # a grid map's pixel size: the scale of its staircase

    @classmethod
    def build(cls, water: Polygon, start: XY, end: XY, *, margin_m: float, step_m: float,
              source: str = "map", resolution_m: float | None = None, extend_ends: bool = False,
              tangent_widths: float | None = None) -> ReachFrame:
        """The frame of a reach. ``tangent_widths``: the chords are normal to the centreline's
        direction over ± that many typical widths (default: a few metres, the local normal)."""
        width = typical_width_m(water)
        free_check = _largest_polygon(water.buffer(-margin_m)) if margin_m > 0 else water
        build = water.buffer(-(margin_m + INSET_M))
        parts = [p for p in shapely.get_parts(build) if isinstance(p, Polygon) and not p.is_empty]
        if not parts:
            raise BadInputError(source, "margin_m", f"{margin_m:g} m leaves no water "
                                f"(typical width {width:.0f} m)")
        sp = Point(start)
        free = min(parts, key=lambda p: (p.distance(sp), -p.area))
        skipped: list[tuple[str, XY]] = []
        for p in parts:
            if p is not free and p.area > 100.0:  # smaller bits are buffer slivers, not reaches
                c = p.representative_point()
                skipped.append((f"skipped {p.area:.0f} m² of water cut off by a stretch narrower than "
                                f"2 × margin ({2 * margin_m:g} m)", (c.x, c.y)))
        start_in = nearest_inside(free, start)
        end_in = nearest_inside(free, end)
        if free.distance(Point(end)) > max(2 * width, 50.0):
            # Where the free water ends on the way: the nearest free point to the far end.
            skipped.append((f"the reach is narrower than 2 × margin ({2 * margin_m:g} m) on the way to the "
                            "far end; planning stops there", end_in))
        graph = MedialGraph.build(water)
        mid = graph.path(start_in, end_in)
        pts = np.vstack([np.asarray([start_in]), mid, np.asarray([end_in])])
        centre = _smooth(pts, width)
        if extend_ends:  # the passes of L-Cover and T-Cover run on to the reach's ends
            centre = _extend_ends(centre, water, width)
        line = LineString(centre)
        stations = _stations(line, water, free, step_m, width, tangent_widths, limit_turning=extend_ends)
        if not stations:
            raise BadInputError(source, "geometry", "no cross-section of the reach has free water")
        shapely.prepare(free_check)
        shapely.prepare(free)
        return cls(water, free_check, free, line, stations, start_in, end_in, margin_m, width, skipped, graph,
                   resolution_m)

    @property
    def max_water_width_m(self) -> float:
        return max(s.water_width_m for s in self.stations)


def _largest_polygon(g: shapely.Geometry) -> Polygon:
    parts = [p for p in shapely.get_parts(g) if isinstance(p, Polygon)]
    if len(parts) == 1:
        return parts[0]
    return shapely.MultiPolygon(parts) if parts else Polygon()


def nearest_inside(poly: Polygon, xy: XY) -> XY:
    """``xy`` if the polygon covers it, else the nearest point a hair inside."""
    p = Point(xy)
    if poly.covers(p):
        return (float(xy[0]), float(xy[1]))
    # On the boundary is enough: legs are checked against a region INSET_M larger.
    q = nearest_points(poly, p)[0]
    return (float(q.x), float(q.y))


def _smooth(pts: FloatArray, width: float) -> FloatArray:
    seg = np.hypot(*np.diff(pts, axis=0).T)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(u[-1])
    if total <= 0:
        return pts
    h = max(0.5, min(width / 4.0, 10.0))
    n = max(2, int(math.ceil(total / h)) + 1)
    us = np.linspace(0.0, total, n)
    xs = np.interp(us, u, pts[:, 0])
    ys = np.interp(us, u, pts[:, 1])
    k = max(1, int(round(width / h)))
    if n > 2 * k + 1:
        kernel = np.ones(2 * k + 1) / (2 * k + 1)
        xs = np.convolve(np.pad(xs, k, mode="edge"), kernel, mode="valid")
        ys = np.convolve(np.pad(ys, k, mode="edge"), kernel, mode="valid")
    return np.column_stack([xs, ys])


def _extend_ends(pts: FloatArray, water: Polygon, width: float) -> FloatArray:
    """Replace the last half width at both ends by a straight run on to the water's edge.

    The medial axis ends about half a width short of a reach's cut end, bending
    into a corner (the corners' bisectors), so cross-sections stopped short and
    the passes fanned in to the axis's end, leaving the end of the reach unswept.
    The new ends go straight on in the river's direction over the width before.
    """
    seg = np.hypot(*np.diff(pts, axis=0).T)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(u[-1])
    trim = min(width / 2.0, total / 4.0)
    if len(pts) < 3 or trim <= 0:
        return pts

    def at(x: float) -> FloatArray:
        return np.asarray([np.interp(x, u, pts[:, 0]), np.interp(x, u, pts[:, 1])])

    step = max(0.5, min(width / 10.0, 5.0))
    ts = np.arange(step, 2.0 * width + step / 2, step)
    keep = (u > trim) & (u < total - trim)
    body = np.vstack([at(trim)[None], pts[keep], at(total - trim)[None]])
    out = [body]
    for a, b, first in ((trim, min(trim + width, total / 2.0), True),
                        (total - trim, max(total - trim - width, total / 2.0), False)):
        p0, d = at(a), at(a) - at(b)
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        ext = p0 + ts[:, None] * (d / n)
        inside = shapely.contains_xy(water, ext[:, 0], ext[:, 1])
        m = len(ext) if inside.all() else int(np.argmin(inside))
        if m:
            if first:
                out.insert(0, ext[:m][::-1])
            else:
                out.append(ext[:m])
    return np.vstack(out)


def _boundary_segments(poly: shapely.Geometry) -> tuple[FloatArray, FloatArray]:
    """Start and end points of every edge of every ring."""
    starts, ends = [], []
    for ring in shapely.get_rings(poly):
        xy = shapely.get_coordinates(ring)
        starts.append(xy[:-1])
        ends.append(xy[1:])
    return np.vstack(starts), np.vstack(ends)


#: Rays per STRtree query in _crossings: bounds the candidate pairs held at once (a long
#: ray's box holds hundreds of edges: 3.8 million pairs, ~400 MB, for T-Cover on the Vistula).
RAYS_PER_QUERY = 500


def _crossings(poly: shapely.Geometry, p0: FloatArray, d: FloatArray, length: float) -> list[FloatArray]:
    """Sorted parameters t in [0, length] where rays p0 + t·d cross the rings of ``poly``."""
    a, b = _boundary_segments(poly)
    tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    rays = shapely.linestrings(np.stack([p0, p0 + length * d], axis=1))
    e = b - a
    out: list[FloatArray] = []
    for k0 in range(0, len(p0), RAYS_PER_QUERY):
        ri, si = tree.query(rays[k0 : k0 + RAYS_PER_QUERY])
        ri = ri + k0
        rx, ry, ex, ey = d[ri, 0], d[ri, 1], e[si, 0], e[si, 1]
        w0, w1 = a[si, 0] - p0[ri, 0], a[si, 1] - p0[ri, 1]
        den = rx * ey - ry * ex
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        # Where along the edge first, then (for the few within it) along the ray.
        v = (w0 * ry - w1 * rx) / den
        m = np.nonzero(ok & (v >= 0) & (v < 1))[0]
        t = (w0[m] * ey[m] - w1[m] * ex[m]) / den[m]
        hit = (t >= 0) & (t <= length)
        rk, t = ri[m][hit], t[hit]
        order = np.lexsort((t, rk))
        rk, t = rk[order], t[order]
        bounds = np.searchsorted(rk, np.arange(k0, min(k0 + RAYS_PER_QUERY, len(p0)) + 1))
        out.extend(t[bounds[k] : bounds[k + 1]] for k in range(len(bounds) - 1))
    return out


def _inside_intervals(ts: FloatArray, inside_at_0: bool, length: float) -> list[tuple[float, float]]:
    edges = ([0.0] if inside_at_0 else []) + ts.tolist() + ([float(length)] if (len(ts) + inside_at_0) % 2 else [])
    return list(zip(edges[0::2], edges[1::2], strict=True))  # an even count by construction


def _clip(ivals: list[tuple[float, float]], lo: float, hi: float) -> list[tuple[float, float]]:
    return [(max(a, lo), min(b, hi)) for a, b in ivals if min(b, hi) > max(a, lo)]


#: Neighbouring chords (L-Cover's, normal to the centreline's local direction) may turn (radians) by at most this
#: fraction of the station step over their half-length: where the centreline bends faster (the
#: straight run _extend_ends adds, a sharp bend of a wide reach), chords 10 m apart crossed inside
#: the water and every lane out there zig-zagged back and forth (the Vistula: 61 such pairs of
#: stations). There the normals are taken over ± CHORD_TANGENT_WIDTHS typical widths instead,
#: blended in over CHORD_BLEND_STATIONS stations either side.
CHORD_TURN_FRACTION = 0.5
CHORD_TANGENT_WIDTHS = 0.25
CHORD_BLEND_STATIONS = 10


def _stations(line: LineString, water: Polygon, free: Polygon, step_m: float, width: float,
              tangent_widths: float | None = None, limit_turning: bool = False) -> list[Station]:
    """Stations every ``step_m`` along ``line``; ``limit_turning`` (the frames whose passes run on to
    the reach's ends, with local normals: L-Cover's): neighbouring chords do not cross in the water
    (CHORD_TURN_FRACTION)."""
    total = line.length
    a = min(step_m / 2.0, total / 2.0)
    count = max(1, int(math.ceil((total - 2 * a) / step_m)) + 1)
    us = np.linspace(a, total - a, count) if count > 1 else np.asarray([total / 2.0])
    d = min(step_m / 2.0, width / 4.0, 5.0) if tangent_widths is None else tangent_widths * width
    xy = shapely.get_coordinates(line)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])

    def at(u: FloatArray) -> FloatArray:
        return np.column_stack([np.interp(u, cum, xy[:, 0]), np.interp(u, cum, xy[:, 1])])

    def normals(d: float) -> FloatArray:
        tan = at(np.clip(us + d, 0, total)) - at(np.clip(us - d, 0, total))
        tan /= np.maximum(np.hypot(tan[:, 0], tan[:, 1]), 1e-12)[:, None]
        return np.column_stack([-tan[:, 1], tan[:, 0]])

    p = at(us)
    nrm = normals(d)
    hull = Polygon(water.exterior)
    chords = _chords(p, nrm, us, water, hull, free, width)
    if limit_turning and tangent_widths is None and count > 2:
        # Where neighbouring chords would cross inside the water, smoother normals there.
        half = np.asarray([0.0 if st is None else max(-st.intervals[0][0], st.intervals[-1][1]) for st in chords])
        th = np.unwrap(np.arctan2(nrm[:, 1], nrm[:, 0]))
        fast = np.maximum(half[:-1], half[1:]) * np.abs(np.diff(th)) > CHORD_TURN_FRACTION * np.diff(us)
        if fast.any():
            k = CHORD_BLEND_STATIONS
            mask = np.zeros(count + 2 * k)
            mask[k : k + count - 1] += fast
            mask[k + 1 : k + count] += fast
            kernel = np.ones(2 * k + 1) / (2 * k + 1)
            w = np.clip(np.convolve(np.minimum(np.convolve(mask, np.ones(2 * k + 1), "same"), 1.0), kernel, "same"),
                        0.0, 1.0)[k : k + count]
            redo = np.nonzero(w > 1e-6)[0]
            smooth = normals(max(d, CHORD_TANGENT_WIDTHS * width))
            mixed = (1.0 - w[redo, None]) * nrm[redo] + w[redo, None] * smooth[redo]
            mixed /= np.maximum(np.hypot(mixed[:, 0], mixed[:, 1]), 1e-12)[:, None]
            for i, st in zip(redo, _chords(p[redo], mixed, us[redo], water, hull, free, width), strict=True):
                chords[i] = st
    return [st for st in chords if st is not None]


def _chords(p: FloatArray, nrm: FloatArray, us: FloatArray, water: Polygon, hull: Polygon, free: Polygon,
            width: float) -> list[Station | None]:
    """The station at each centre ``p`` with its chord along ``nrm`` (None: no free water on it)."""
    half = max(4.0 * width, 100.0)
    p0 = p - half * nrm
    length = 2 * half
    cross_h = _crossings(hull, p0, nrm, length)
    cross_w = _crossings(water, p0, nrm, length)
    cross_f = _crossings(free, p0, nrm, length)
    in_h = shapely.contains_xy(hull, p0[:, 0], p0[:, 1])
    in_w = shapely.contains_xy(water, p0[:, 0], p0[:, 1])
    in_f = shapely.contains_xy(free, p0[:, 0], p0[:, 1])
    out: list[Station | None] = []
    for i in range(len(us)):
        hull_iv = _inside_intervals(cross_h[i], bool(in_h[i]), length)
        if not hull_iv:
            out.append(None)
            continue
        # The bank-to-bank chord is the hull interval at (or nearest to) the centre.
        lo, hi = min(hull_iv, key=lambda iv: 0.0 if iv[0] <= half <= iv[1] else min(abs(iv[0] - half), abs(iv[1] - half)))
        wiv = _clip(_inside_intervals(cross_w[i], bool(in_w[i]), length), lo, hi)
        fiv = _clip(_inside_intervals(cross_f[i], bool(in_f[i]), length), lo, hi)
        fiv = [(x - half, y - half) for x, y in fiv if y - x > 1e-6]
        if not fiv:
            out.append(None)
            continue
        out.append(Station(float(us[i]), (float(p[i, 0]), float(p[i, 1])),
                           (float(nrm[i, 0]), float(nrm[i, 1])), tuple(fiv),
                           float(sum(y - x for x, y in wiv))))
    return out
