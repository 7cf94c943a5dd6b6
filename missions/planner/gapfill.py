"""Side arms: sweep the reachable water a pattern's passes left out.

Tributary stubs and harbour basins open off the main channel; passes along (or
across) the river skip them. After a pattern is planned, each uncovered patch of
reachable water larger than ``min_area`` gets a small lawn-mower sweep along its
long axis, entered and left by legal transits from the nearest waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from missions.planner.frame import ReachFrame
from missions.planner.routing import Router
from missions.river.geo import FloatArray

#: Path points per piece when the swept area is built (see GapFill.apply).
SWEPT_CHUNK = 200


@dataclass(frozen=True)
class GapFill:
    spacing_m: float
    footprint_m: float

    def apply(self, frame: ReachFrame, router: Router, pts: FloatArray, roles: list[str],
              lines: list[int | None]) -> tuple[FloatArray, list[str], list[int | None]]:
        s = self.spacing_m
        # Buffered in pieces of SWEPT_CHUNK points and united: one buffer of a long,
        # self-overlapping path is ~3× slower (Vistula T-Cover 1.65 s → 0.59 s), same area.
        chunks = [LineString(pts[i : i + SWEPT_CHUNK + 1]) for i in range(0, max(len(pts) - 1, 1), SWEPT_CHUNK)]
        swept = shapely.union_all(shapely.buffer(chunks, self.footprint_m / 2.0, quad_segs=4))
        reach = shapely.intersection(frame.free_check.buffer(self.footprint_m / 2.0, quad_segs=4), frame.water)
        gaps = [g for g in shapely.get_parts(reach.difference(swept))
                if isinstance(g, Polygon) and g.area > max(20.0 * s * s, 400.0)]
        if not gaps:
            return pts, roles, lines
        next_line = max((ln for ln in lines if ln is not None), default=-1) + 1
        inserts: list[tuple[int, FloatArray, list[str], list[int | None]]] = []
        for g in gaps:
            sweep = self._sweep(frame, g)
            if len(sweep) < 2:
                continue
            d = np.hypot(pts[:, 0] - sweep[0][0][0], pts[:, 1] - sweep[0][0][1])
            k = int(np.argmin(d))
            home = (float(pts[k, 0]), float(pts[k, 1]))
            targets: list[tuple[tuple[float, float], str, int | None]] = []
            for j, (a, b) in enumerate(sweep):
                targets.append((a, "transit" if j == 0 else "turn", None))
                targets.append((b, "survey", next_line))
                next_line += 1
            targets.append((home, "transit", None))
            seq_pts: list[FloatArray] = []
            seq_roles: list[str] = []
            seq_lines: list[int | None] = []
            cur = home
            for to, role, line in targets:
                for q in router.route(cur, to)[1:]:
                    seq_pts.append(q)
                    seq_roles.append(role)
                    seq_lines.append(line)
                cur = to
            inserts.append((k, np.asarray(seq_pts), seq_roles, seq_lines))
        for k, ip, ir, il in sorted(inserts, key=lambda t: -t[0]):
            pts = np.vstack([pts[: k + 1], ip, pts[k + 1 :]])
            roles = roles[: k + 1] + ir + roles[k + 1 :]
            lines = lines[: k + 1] + il + lines[k + 1 :]
        return pts, roles, lines

    def _sweep(self, frame: ReachFrame, gap: Polygon) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Boustrophedon lines across ``gap`` (spacing s along its long axis), inside the free water."""
        rect = shapely.get_coordinates(gap.minimum_rotated_rectangle)[:4]
        e1, e2 = rect[1] - rect[0], rect[2] - rect[1]
        long_axis, short_axis = (e1, e2) if np.hypot(*e1) >= np.hypot(*e2) else (e2, e1)
        ul = long_axis / max(float(np.hypot(*long_axis)), 1e-9)
        us = short_axis / max(float(np.hypot(*short_axis)), 1e-9)
        c = np.asarray(gap.centroid.coords[0])
        width = float(np.hypot(*short_axis))
        length = float(np.hypot(*long_axis))
        n = max(1, math.ceil(width / self.spacing_m))
        offs = (np.arange(n) - (n - 1) / 2.0) * (width / n)
        region = frame.free.intersection(gap.buffer(self.footprint_m))
        out: list[tuple[tuple[float, float], tuple[float, float]]] = []
        for i, o in enumerate(offs):
            p0 = c + o * us - length * ul
            p1 = c + o * us + length * ul
            cut = shapely.intersection(LineString([p0, p1]), region)
            pieces = [q for q in shapely.get_parts(cut) if isinstance(q, LineString) and q.length > 1.0]
            for q in sorted(pieces, key=lambda q: q.length, reverse=True)[:1]:
                a, b = shapely.get_coordinates(q)[[0, -1]]
                if i % 2:
                    a, b = b, a
                out.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
        return out
