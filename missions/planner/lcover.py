"""L-Cover: passes parallel to the banks, their number set by width clusters.

Cross-sections every Δw are clustered by the number of passes their width
needs at spacing s (the objective :class:`FewestPasses`); clusters shorter than
``min_cluster_m`` merge into the neighbour needing more passes
(:class:`WidthClustering`). In a cluster with n passes the boat runs n passes
back and forth: odd n ends at the cluster's far end, even n returns to its
start and then transits down the middle to the next cluster.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from missions.geo import FloatArray
from missions.planner.base import (
    Cluster,
    PlanParams,
    Proposal,
    RunBuilder,
    line_sigma_m,
    middle_points,
)
from missions.planner.frame import ReachFrame, Station
from missions.planner.lanes import (
    EITHER_SIDE,
    FewestPasses,
    Layout,
    WidthClustering,
    lane_points,
    pass_bands,
    pass_tolerances,
    section_layout,
    smooth_lanes,
    wedge_start,
    without_pockets,
)
from missions.planner.sections import (
    WAYPOINT_EXTRA_PER_KM,
    ShortestSections,
    choose_sections,
    lane_estimates,
)
from missions.planner.snake import _Snake, emit, for_current, joinable, lane_along


class LCover:
    name = "lcover"

    def __init__(self, velocity: Callable[[FloatArray], FloatArray] | None = None, joins: bool = True) -> None:
        #: With a current (``velocity``: points → east, north m/s) the lanes of a section on its
        #: own go in the order the current favours (:func:`for_current`); ``joins`` False: every
        #: section on its own (no snakes across section ends). None: as in still water.
        self.velocity = velocity
        self.joins = joins
        #: Set by :meth:`propose` when, with the current, no section is on its own to reorder:
        #: the plan would be the current-blind one's (the pipeline then skips it).
        self.same_as_blind = False

    def station_step_m(self, params: PlanParams) -> float:
        return params.delta_w

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        s, m = params.spacing_m, params.margin_m
        sts = frame.stations
        objective = FewestPasses(s, m)
        counts = [objective.passes(st) for st in sts]
        u = np.asarray([st.u_m for st in sts])
        sigma = line_sigma_m(frame, params)
        if params.min_cluster_m is None:
            k = wedge_start(sts, objective)
            return self._snakes(frame, without_pockets(sts[:k], s, frame.water), params, u[:k], counts[:k], sigma)
        groups = WidthClustering(params.min_cluster_m).clusters(u, counts)
        b = RunBuilder()
        clusters: list[Cluster] = []
        for c, (i0, i1, n) in enumerate(groups):
            i1x = min(i1 + 1, len(sts) - 1) if c + 1 < len(groups) else i1
            seg = sts[i0 : i1x + 1]
            st0 = seg[0]
            clusters.append(Cluster(st0.u_m, seg[-1].u_m, n,
                                    (st0.point(st0.intervals[0][0]), st0.point(st0.intervals[-1][1]))))
            lanes = list(range(n))
            grid = smooth_lanes(seg, lane_points(seg, n, s, m, params.tolerance_m), sigma, s)
            cur = b.cur
            if cur is not None:
                if np.hypot(*(grid[0, n - 1] - cur)) < np.hypot(*(grid[0, 0] - cur)):
                    lanes.reverse()
            tols = pass_tolerances(seg, grid, params)
            fwd = [True] * n
            for j, k in enumerate(lanes):
                fwd[k] = j % 2 == 0
            bands = pass_bands(seg, grid, params, fwd)
            for k in lanes:
                b.add(grid[:, k] if fwd[k] else grid[::-1, k], "survey", tolerance_m=tols[k],
                      straddle=bands[k])
            last_cluster = c + 1 == len(groups)
            if n % 2 == 0 and not (last_cluster and params.end_behaviour == "return"):
                b.add(middle_points(seg), "transit", straddle=EITHER_SIDE)
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit", straddle=EITHER_SIDE)
        return Proposal(b.runs, clusters)

    def _snakes(self, frame: ReachFrame, sts: list[Station], params: PlanParams, u: FloatArray,
                counts: list[int], sigma: float) -> Proposal:
        """Sections (choose_sections) whose lanes are joined into one snake where neighbouring
        sections allow (:func:`joinable`, :meth:`_Snake.join`); elsewhere each turns at its ends.
        ``sts``: the frame's stations without their pockets (:func:`without_pockets`)."""
        cache: dict[tuple[int, int, int], Layout] = {}

        def layouts_for(groups: list[tuple[int, int, int]]) -> list[Layout]:
            out = []
            for c, (i0, i1, n) in enumerate(groups):
                i1x = min(i1 + 1, len(sts) - 1) if c + 1 < len(groups) else i1
                if (i0, i1x, n) not in cache:
                    cache[(i0, i1x, n)] = section_layout(sts[i0 : i1x + 1], n, params, sigma)
                out.append(cache[(i0, i1x, n)])
            return out

        # The lines' own turning, measured on the cheapest sections' lanes, sets what the U-turns may add.
        first = ShortestSections(params.delta_w, 2.0 * params.spacing_m).clusters(u, counts)
        line, _ = lane_estimates(layouts_for(first[::3]), params.tolerance_m)  # every third: CPU
        channels = np.asarray([len(st.intervals) for st in sts])

        def waypoints(groups: list[tuple[int, int, int]]) -> float:
            return lane_estimates(layouts_for(groups), params.tolerance_m)[1] + WAYPOINT_EXTRA_PER_KM

        groups = choose_sections(u, counts, params, line, channels, waypoints)
        layouts = layouts_for(groups)
        if self.velocity is not None:
            velocity = self.velocity
            ok = [self.joins and joinable(a, b) for a, b in zip(layouts[:-1], layouts[1:], strict=True)]
            alone = [not ((k > 0 and ok[k - 1]) or (k < len(ok) and ok[k])) for k in range(len(layouts))]
            if self.joins and not any(alone):
                self.same_as_blind = True
                return Proposal([], [])
            layouts = [for_current(lay, lane_along(lay, velocity)) if alone[k] else lay
                       for k, lay in enumerate(layouts)]
        clusters = [Cluster(lay.seg[0].u_m, lay.seg[-1].u_m, lay.n,
                            (lay.seg[0].point(lay.seg[0].intervals[0][0]), lay.seg[0].point(lay.seg[0].intervals[-1][1])))
                    for lay in layouts]
        b = RunBuilder()
        i = 0
        while i < len(layouts):
            snake = self._start(layouts[i], b.cur)
            j = i
            while self.joins and j + 1 < len(layouts) and joinable(layouts[j], layouts[j + 1]):
                joined = snake.join(layouts[j], layouts[j + 1], params, sigma)
                if joined is None:
                    break
                layouts[j + 1] = joined
                j += 1
            order = self._end(snake, layouts[j])
            if order is None:  # the joins made a loop: every section on its own
                for k in range(i, j + 1):
                    one = self._start(layouts[k], b.cur)
                    emit(b, one, self._end(one, layouts[k]) or [])
            else:
                emit(b, snake, order)
            i = j + 1
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit", straddle=EITHER_SIDE)
        return Proposal(b.runs, clusters)

    @staticmethod
    def _start(lay: Layout, cur: FloatArray | None) -> _Snake:
        flip = cur is not None and float(np.hypot(*(lay.grid[0, -1] - cur))) < float(np.hypot(*(lay.grid[0, 0] - cur)))
        return _Snake(lay, flip, len(lay.seg) - 1)

    @staticmethod
    def _end(snake: _Snake, last: Layout) -> list[tuple[int, bool]] | None:
        c = last.grid.shape[1]
        snake.add_rows(last, len(last.seg) - 1, len(last.seg), list(range(c)))
        return snake.finish()
