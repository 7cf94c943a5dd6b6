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
from missions.planner.base import Cluster, PlanParams, Proposal, RunBuilder, middle_points
from missions.planner.frame import INSET_M, ReachFrame, Station

SLACK_PASSES = 0.02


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


def pass_point(st: Station, k: int, n: int, spacing_m: float, margin_m: float) -> tuple[float, float]:
    """Pass k of n across a station, counted from the right bank."""
    f = st.free_length_m
    e0 = min(max(0.0, spacing_m / 2.0 - margin_m - INSET_M), f / 2.0)
    pos = f / 2.0 if n == 1 else e0 + k * (f - 2 * e0) / (n - 1)
    return st.at_free_coordinate(pos)


class LCover:
    name = "lcover"

    def station_step_m(self, params: PlanParams) -> float:
        return params.delta_w

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        s, m = params.spacing_m, params.margin_m
        sts = frame.stations
        objective = FewestPasses(s, m)
        counts = [objective.passes(st) for st in sts]
        min_len = params.min_cluster_m or max(10 * params.delta_w, 2 * frame.width_m)
        u = np.asarray([st.u_m for st in sts])
        groups = WidthClustering(min_len).clusters(u, counts)
        b = RunBuilder()
        clusters: list[Cluster] = []
        for c, (i0, i1, n) in enumerate(groups):
            i1x = min(i1 + 1, len(sts) - 1) if c + 1 < len(groups) else i1
            seg = sts[i0 : i1x + 1]
            st0 = seg[0]
            clusters.append(Cluster(st0.u_m, seg[-1].u_m, n,
                                    (st0.point(st0.intervals[0][0]), st0.point(st0.intervals[-1][1]))))
            lanes = list(range(n))
            cur = b.cur
            if cur is not None:
                first = np.asarray(pass_point(st0, 0, n, s, m))
                last = np.asarray(pass_point(st0, n - 1, n, s, m))
                if np.hypot(*(last - cur)) < np.hypot(*(first - cur)):
                    lanes.reverse()
            for j, k in enumerate(lanes):
                order = seg if j % 2 == 0 else seg[::-1]
                b.add([pass_point(st, k, n, s, m) for st in order], "survey")
            last_cluster = c + 1 == len(groups)
            if n % 2 == 0 and not (last_cluster and params.end_behaviour == "return"):
                b.add(middle_points(seg), "transit")
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs, clusters)
