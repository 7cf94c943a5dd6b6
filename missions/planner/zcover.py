"""Z-Cover: one zig-zag pass from bank to bank.

From the current point on one bank, d rays at angles θ0 + iα from the downriver
direction are cast towards the opposite bank; each hit is a candidate next
vertex. The objective picks one: :class:`EqualTriangles` keeps the new
triangle's area within Δε of the previous one (the paper's Z-Cover);
:class:`FixedAngle` always takes one angle (the manual-survey baseline, 45°).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from shapely.geometry import LineString

from missions.planner.base import PlanParams, Proposal, RunBuilder, middle_points
from missions.planner.frame import ReachFrame, nearest_inside
from missions.river.geo import FloatArray


def triangle_area(a: FloatArray, b: FloatArray, c: FloatArray) -> float:
    return float(abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])) / 2.0)


class ZObjective(Protocol):
    def angles_deg(self, params: PlanParams) -> list[float]: ...

    def choose(self, areas: list[float], prev_area: float | None) -> int: ...


@dataclass(frozen=True)
class FixedAngle:
    angle_deg: float

    def angles_deg(self, params: PlanParams) -> list[float]:
        return [self.angle_deg]

    def choose(self, areas: list[float], prev_area: float | None) -> int:
        return 0


@dataclass(frozen=True)
class EqualTriangles:
    """Pick the ray whose triangle area is closest to the previous one.

    Within the band |A − A_prev| ≤ Δε·A_prev, the candidate closest to A_prev wins
    (ties: the smaller angle); with none in the band, still the closest.
    """

    theta0_deg: float
    alpha_deg: float
    rays: int
    delta_eps: float
    first_deg: float

    def angles_deg(self, params: PlanParams) -> list[float]:
        return [self.theta0_deg + i * self.alpha_deg for i in range(self.rays)]

    def choose(self, areas: list[float], prev_area: float | None) -> int:
        if prev_area is None or prev_area <= 0:
            return min(range(len(areas)), key=lambda i: abs(self.angles_deg_hint(i) - self.first_deg))
        cost = [abs(a - prev_area) / prev_area for a in areas]
        return min(range(len(areas)), key=lambda i: (cost[i] > self.delta_eps, cost[i], i))

    def angles_deg_hint(self, i: int) -> float:
        return self.theta0_deg + i * self.alpha_deg


class ZCover:
    """The zig-zag strategy; the objective makes it equal-triangles or fixed-angle."""

    def __init__(self, objective: ZObjective, name: str) -> None:
        self.objective = objective
        self.name = name

    def station_step_m(self, params: PlanParams) -> float:
        return max(0.5, min(params.spacing_m / 2.0, 5.0))

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        sts = frame.stations
        right = np.asarray([st.point(st.intervals[0][0]) for st in sts])
        left = np.asarray([st.point(st.intervals[-1][1]) for st in sts])
        banks = (right, left)
        u = np.asarray([st.u_m for st in sts])
        tang = np.asarray([(st.normal[1], -st.normal[0]) for st in sts])
        nrm = np.asarray([st.normal for st in sts])
        widths = np.hypot(*(left - right).T)
        angles = self.objective.angles_deg(params)
        side = 0  # start on the right bank
        i = 0.0
        verts = [right[0]]
        prev_area: float | None = None
        n = len(sts)
        advances = [float(u[0])]
        while True:
            k = int(i)
            p = verts[-1]
            other = banks[1 - side]
            toward = 1.0 if side == 0 else -1.0
            reach = 3.0 * float(widths[max(0, k - 5) : k + 6].max()) + 20.0
            hi = int(np.searchsorted(u, u[k] + 2 * reach)) + 1
            sub = other[k : min(hi, n)]
            cands: list[tuple[FloatArray, float]] = []
            if len(sub) >= 2:
                for q, j in _ray_hits(p, tang[k], toward * nrm[k], angles, sub, reach):
                    j += k
                    if j > i + 1e-6:
                        cands.append((q, j))
            if not cands:
                # No ray reached the other bank (a bend, an island): cross at the
                # station one local width downriver, as a 45° leg would.
                if k >= n - 2:
                    break
                step = max(1, int(round(float(widths[k]) / max(u[1] - u[0], 1e-9)))) if n > 1 else 1
                j2 = min(n - 1, k + step)
                cands = [(np.asarray(nearest_inside(frame.free, tuple(other[j2]))), float(j2))]
            # Prefer legs that stay in the free water; route round land only if none does.
            legal = [c for c in cands if frame.free_check.covers(LineString([p, c[0]]))]
            if legal:
                cands = legal
            if len(verts) >= 2:
                areas = [triangle_area(verts[-2], verts[-1], q) for q, _ in cands]
                pick = self.objective.choose(areas, prev_area)
                prev_area = areas[pick]
            else:
                pick = self.objective.choose([0.0] * len(cands), None)
            q, j = cands[pick]
            # Bank polylines join chord ends, so a hit can sit a hair outside the free water.
            q = np.asarray(nearest_inside(frame.free, (float(q[0]), float(q[1]))))
            if j >= n - 1:
                break
            verts.append(q)
            advances.append(float(np.interp(j, np.arange(n), u)))
            if len(verts) == 3:
                prev_area = triangle_area(verts[0], verts[1], verts[2])
            i = j
            side = 1 - side
        # Finish on the far bank at the last station, unless that is a stub much
        # shorter than the legs so far (its area is covered by the previous leg's swath).
        adv = np.diff([st_u for st_u in advances]) if len(advances) > 1 else np.asarray([0.0])
        remaining = float(u[-1] - advances[-1])
        if remaining >= 0.5 * float(np.median(adv)) or len(verts) < 3:
            verts.append(banks[1 - side][-1])
        b = RunBuilder()
        b.add([tuple(verts[0])], "transit")
        for v in verts[1:]:
            b.add([tuple(b.cur), tuple(v)] if b.cur is not None else [tuple(v)], "survey")
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs)


def _ray_hits(p: FloatArray, tangent: FloatArray, across: FloatArray, angles: list[float],
              bank: FloatArray, reach: float) -> list[tuple[FloatArray, float]]:
    """First hit of each ray with the bank polyline: (point, fractional bank index)."""
    th = np.radians(np.asarray(angles))
    d = np.cos(th)[:, None] * tangent[None, :] + np.sin(th)[:, None] * across[None, :]  # (R, 2)
    a, e = bank[:-1], np.diff(bank, axis=0)  # (S, 2)
    w = a[None, :, :] - p[None, None, :]  # (1, S, 2)
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (R, S)
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
    v = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    hit = ok & (t > 1e-9) & (t <= reach) & (v >= 0) & (v <= 1)
    t = np.where(hit, t, np.inf)
    out = []
    for r in range(len(angles)):
        s_idx = int(np.argmin(t[r]))
        if not np.isfinite(t[r, s_idx]):
            continue
        out.append((p + t[r, s_idx] * d[r], float(s_idx + v[r, s_idx])))
    return out


def zcover_equal_triangles(params: PlanParams) -> ZCover:
    return ZCover(EqualTriangles(params.z_theta0_deg, params.z_alpha_deg, params.z_rays,
                                 params.z_delta_eps, params.z_fixed_deg), "zcover")


def zcover_fixed(params: PlanParams) -> ZCover:
    return ZCover(FixedAngle(params.z_fixed_deg), "zcover-fixed")
