"""T-Cover: transverse lawn-mower lines, perpendicular to the banks, following the meanders.

Cross-sections come from a fine station grid; the next line is the farthest
cross-section whose ends and centre are all within s of the previous line's
(:class:`MaxGap`), so no gap along either bank exceeds the spacing on bends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from missions.geo import FloatArray
from missions.planner.base import PlanParams, Proposal, RunBuilder, middle_points
from missions.planner.frame import ReachFrame, Station

#: Lines are placed where the largest gap reaches this fraction of s: the gap is
#: linear between stations only approximately, and a bend's gap opens on the far
#: side of the line too (measured on the Roanoke: 1.0 left 98.7 % covered) ...
GAP_FRACTION = 0.95
#: ... rising to this on long lines: what is left unswept there (at the bend's far side,
#: at the corners where a line meets the leg along the bank) is about the same area per
#: line, so a smaller part of a wide river's. Measured at 0.98 everywhere: Thames 1.181 →
#: 1.145 × ideal at 99.68 % covered, but the Roanoke (31 m) 98.97 %.
GAP_FRACTION_LONG = 0.98
#: Lines shorter than this many spacings keep GAP_FRACTION, longer than twice it GAP_FRACTION_LONG.
LONG_LINE_SPACINGS = 5.0
#: The lines are normal to the centreline's direction over ± this many typical widths,
#: not the local normal: where the centreline bends tighter than the river is wide (a
#: confluence beside an island, a sharp bend) the local normals fan the lines into a
#: point on the inner bank, crossing each other. Over ±2 widths the lines stay within
#: 15° of the local normal at 99 % of the stations (Vistula; 24° at most) and run parallel:
#: Vistula 1.32 → 1.24 × ideal, Thames 1.19 → 1.18, Roanoke 1.19 → 1.18.
TANGENT_WIDTHS = 2.0


@dataclass(frozen=True)
class MaxGap:
    """Objective: advance as far as possible with every bank gap at most ``spacing_m``.

    A gap is measured across the previous line (along the river at that point),
    not point to point: where the bank wobbles, the chord's end slides along the
    line, which opens no gap, and counting it put lines closer than s.
    """

    spacing_m: float

    def select(self, sts: list[Station]) -> list[int]:
        """Station indices of the lines (no interpolation)."""
        return [i for i, _ in self.select_fractional(sts)]

    def select_fractional(self, sts: list[Station]) -> list[tuple[int, float]]:
        """Lines as (i, φ): the chord a fraction φ of the way from station i to i + 1.

        Between two stations with as many channels the line goes where the largest
        gap reaches s (linear in φ), not at the last whole station: on a station grid
        of s/4 that gave away an eighth of the spacing on every line.
        """
        ends = np.asarray([[*st.point(st.intervals[0][0]), *st.point(st.intervals[-1][1]), *st.centre]
                           for st in sts])
        tan = np.asarray([(st.normal[1], -st.normal[0]) for st in sts])
        channels = np.asarray([len(st.intervals) for st in sts])
        w = np.asarray([st.free_length_m for st in sts]) / (LONG_LINE_SPACINGS * self.spacing_m)
        frac = GAP_FRACTION + (GAP_FRACTION_LONG - GAP_FRACTION) * np.clip(w - 1.0, 0.0, 1.0)

        def gap(e: FloatArray, t: FloatArray, k: int) -> float:
            d = ends[k] - e
            return float(np.abs(d[0::2] * t[0] + d[1::2] * t[1]).max())

        chosen = [(0, 0.0)]
        cur_e, cur_t = ends[0], tan[0]
        i, n = 0, len(sts)
        while i < n - 1:
            s = self.spacing_m * float(frac[i])  # by the length of the line the gap is measured from
            j = i + 1
            while j + 1 < n and gap(cur_e, cur_t, j + 1) <= s:
                j += 1
            phi = 0.0
            if j + 1 < n and channels[j] == channels[j + 1]:
                gj, gk = gap(cur_e, cur_t, j), gap(cur_e, cur_t, j + 1)
                if gk > gj:
                    phi = min(max((s - gj) / (gk - gj), 0.0), 0.999)
            chosen.append((j, phi))
            cur_e = ends[j] + phi * (ends[j + 1] - ends[j]) if phi else ends[j]
            t = tan[j] + phi * (tan[j + 1] - tan[j]) if phi else tan[j]
            cur_t = t / max(float(np.hypot(*t)), 1e-12)
            i = j
        return chosen


def _sections(sts: list[Station], picks: list[tuple[int, float]]) -> list[list[tuple[int, float]]]:
    """Consecutive picked cross-sections with the same number of free intervals (channels)."""
    out: list[list[tuple[int, float]]] = []
    for i, phi in picks:
        if out and len(sts[out[-1][-1][0]].intervals) == len(sts[i].intervals):
            out[-1].append((i, phi))
        else:
            out.append([(i, phi)])
    return out


def _chord(frame: ReachFrame, i: int, phi: float, k: int = 0) -> list[tuple[float, float]]:
    """The ends of free interval k (channel k, from the right bank) at station i + φ.

    Interpolated ends more than a hair outside the free water (a bank corner
    between the stations) fall back to station i's chord.
    """
    sts = frame.stations
    st = sts[i]
    a = np.asarray([st.point(st.intervals[k][0]), st.point(st.intervals[k][1])])
    if phi:
        nx = sts[i + 1]
        b = np.asarray([nx.point(nx.intervals[k][0]), nx.point(nx.intervals[k][1])])
        c = a + phi * (b - a)
        # The ends lie on the free water's edge; a hair outside is legal: inside
        # the (prepared) legal region, which is the free water grown by INSET_M.
        if bool(np.all(shapely.contains_xy(frame.free_check, c[:, 0], c[:, 1]))):
            a = c
    return [(float(a[0, 0]), float(a[0, 1])), (float(a[1, 0]), float(a[1, 1]))]


def _nearer_first(cur: FloatArray | None, ends: list[tuple[float, float]], j: int) -> int:
    """The line parity (even: ``ends`` as they are) that starts a run of lines at the end nearer the boat.

    The parity runs on across sections and channels, so a run's first line could start on
    the far bank: the boat crossed the river (round an island, on a braided reach) to fly
    it back.
    """
    if cur is None:
        return j
    d0 = float(np.hypot(*(np.asarray(ends[0]) - cur)))
    d1 = float(np.hypot(*(np.asarray(ends[1]) - cur)))
    return j if (d0 <= d1) == (j % 2 == 0) else j + 1


class TCover:
    name = "tcover"

    def station_step_m(self, params: PlanParams) -> float:
        return max(0.5, min(params.spacing_m / 4.0, 2.5))

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal:
        sts = frame.stations
        picks = MaxGap(params.spacing_m).select_fractional(sts)
        b = RunBuilder()
        j = 0
        for section in _sections(sts, picks):
            channels = len(sts[section[0][0]].intervals)
            if channels == 1:
                for n_i, (i, phi) in enumerate(section):
                    ends = _chord(frame, i, phi)
                    if n_i == 0:
                        j = _nearer_first(b.cur, ends, j)
                    b.add(ends if j % 2 == 0 else ends[::-1], "survey")
                    j += 1
                continue
            # Islands split the river into channels: cover each channel with its own
            # transverse lines (down one, back up the next) instead of detouring round
            # the island on every line; the channels rejoin below the island.
            # Start with the channel on the side the boat is on (right or left), so
            # the first line is not across the island from it.
            ks = list(range(channels))
            cur = b.cur
            if cur is not None:
                st0 = sts[section[0][0]]
                right, left = np.asarray(st0.point(st0.intervals[0][0])), np.asarray(st0.point(st0.intervals[-1][1]))
                if np.hypot(*(left - cur)) < np.hypot(*(right - cur)):
                    ks.reverse()
            for n_k, k in enumerate(ks):
                order = section if n_k % 2 == 0 else section[::-1]
                for i, phi in order:
                    ends = _chord(frame, i, phi, k)
                    if i == order[0][0]:
                        j = _nearer_first(b.cur, ends, j)
                    b.add(ends if j % 2 == 0 else ends[::-1], "survey",
                          connect="turn" if i != order[0][0] else "transit")
                    j += 1
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs)
