"""T-Cover: transverse lawn-mower lines, perpendicular to the banks, following the meanders.

Cross-sections come from a fine station grid; the next line is the farthest
cross-section whose ends and centre are all within s of the previous line's
(:class:`MaxGap`), so no gap along either bank exceeds the spacing on bends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from missions.planner.base import PlanParams, Proposal, RunBuilder, middle_points
from missions.planner.frame import ReachFrame, Station


@dataclass(frozen=True)
class MaxGap:
    """Objective: advance as far as possible with every bank gap at most ``spacing_m``.

    A gap is measured across the previous line (along the river at that point),
    not point to point: where the bank wobbles, the chord's end slides along the
    line, which opens no gap, and counting it put lines closer than s.
    """

    spacing_m: float

    def select(self, sts: list[Station]) -> list[int]:
        ends = np.asarray([[*st.point(st.intervals[0][0]), *st.point(st.intervals[-1][1]), *st.centre]
                           for st in sts])
        tan = np.asarray([(st.normal[1], -st.normal[0]) for st in sts])
        chosen = [0]
        i = 0
        while i < len(sts) - 1:
            j = i + 1
            while j + 1 < len(sts):
                d = ends[j + 1] - ends[i]
                gaps = np.abs(d[0::2] * tan[i, 0] + d[1::2] * tan[i, 1])
                if gaps.max() > self.spacing_m:
                    break
                j += 1
            chosen.append(j)
            i = j
        return chosen


def _sections(sts: list[Station], picks: list[int]) -> list[list[int]]:
    """Consecutive picked cross-sections with the same number of free intervals (channels)."""
    out: list[list[int]] = []
    for i in picks:
        if out and len(sts[out[-1][-1]].intervals) == len(sts[i].intervals):
            out[-1].append(i)
        else:
            out.append([i])
    return out


class TCover:
    name = "tcover"

    def station_step_m(self, params: PlanParams) -> float:
        return max(0.5, min(params.spacing_m / 4.0, 2.5))

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        sts = frame.stations
        picks = MaxGap(params.spacing_m).select(sts)
        b = RunBuilder()
        j = 0
        for section in _sections(sts, picks):
            channels = len(sts[section[0]].intervals)
            if channels == 1:
                for i in section:
                    st = sts[i]
                    a, e = st.intervals[0]
                    ends = [st.point(a), st.point(e)]
                    b.add(ends if j % 2 == 0 else ends[::-1], "survey")
                    j += 1
                continue
            # Islands split the river into channels: cover each channel with its own
            # transverse lines (down one, back up the next) instead of detouring round
            # the island on every line; the channels rejoin below the island.
            for k in range(channels):
                order = section if k % 2 == 0 else section[::-1]
                for i in order:
                    st = sts[i]
                    a, e = st.intervals[k]
                    ends = [st.point(a), st.point(e)]
                    b.add(ends if j % 2 == 0 else ends[::-1], "survey",
                          connect="turn" if i != order[0] else "transit")
                    j += 1
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs)
