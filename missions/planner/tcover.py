"""T-Cover: transverse lawn-mower lines, perpendicular to the banks, following the meanders.

Cross-sections come from a fine station grid; the next line is the farthest
cross-section whose ends and centre are all within s of the previous line's
(:class:`MaxGap`), so no gap along either bank exceeds the spacing on bends.
"""

from __future__ import annotations

from collections.abc import Callable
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


@dataclass(frozen=True)
class Track:
    """A channel followed across consecutive picked cross-sections: (station, φ, interval) per line.

    A channel keeps its track while it goes on (its interval overlaps most the next
    cross-section's interval that overlaps it most, and back); a sliver between a bar and
    the bank, or an islet splitting one channel, starts a track of its own without
    ending the others'.
    """

    first: int  # index of its first line among the picks
    lines: tuple[tuple[int, float, int], ...]

    @property
    def last(self) -> int:
        return self.first + len(self.lines) - 1


def _overlaps(a: Station, b: Station) -> FloatArray:
    """How far (m) each free interval of ``a`` overlaps each of ``b``'s, across ``b``'s chord."""
    ca, na = np.asarray(a.centre), np.asarray(a.normal)
    cb, nb = np.asarray(b.centre), np.asarray(b.normal)
    off, scale = float((ca - cb) @ nb), float(na @ nb)
    ia = np.sort(off + scale * np.asarray(a.intervals), axis=1)
    ib = np.asarray(b.intervals)
    lo = np.maximum(ia[:, None, 0], ib[None, :, 0])
    hi = np.minimum(ia[:, None, 1], ib[None, :, 1])
    return np.asarray(hi - lo, float)


def tracks(sts: list[Station], picks: list[tuple[int, float]]) -> list[Track]:
    """The picked cross-sections' free intervals, linked into channels (:class:`Track`)."""
    open_: dict[int, list[tuple[int, float, int]]] = {}  # interval index at the last pick → its track's lines
    firsts: dict[int, int] = {}
    done: list[Track] = []
    for p, (i, phi) in enumerate(picks):
        n = len(sts[i].intervals)
        nxt: dict[int, list[tuple[int, float, int]]] = {}
        nfirst: dict[int, int] = {}
        if p:
            prev = sts[picks[p - 1][0]]
            ov = _overlaps(prev, sts[i])
            best_next = ov.argmax(axis=1)
            best_prev = ov.argmax(axis=0)
            for a, lines in open_.items():
                b = int(best_next[a])
                if ov[a, b] > 0 and int(best_prev[b]) == a:
                    nxt[b], nfirst[b] = lines, firsts[a]
                else:
                    done.append(Track(firsts[a], tuple(lines)))
        for k in range(n):
            if k not in nxt:
                nxt[k], nfirst[k] = [], p
            nxt[k].append((i, phi, k))
        open_, firsts = nxt, nfirst
    done.extend(Track(firsts[k], tuple(lines)) for k, lines in open_.items())
    return sorted(done, key=lambda t: (t.first, t.last))


def tour(tracks_: list[Track], chords: list[FloatArray], start: FloatArray,
         fly: Callable[[int, int, int], FloatArray]) -> None:
    """Fly every line of every track once: ``fly(t, a, b)`` flies lines a to b (inclusive,
    backwards if b < a) of track t and returns where the boat is then.

    ``chords[t]``: the ends of track t's lines (n × 2 × 2). The boat may fly a track that
    starts no further down than every track not yet flown ends, from its first or its last
    line not yet flown; downriver, it stops before the line where another track not yet
    flown ends. Of those, it flies the one whose start is nearest, counting the way on to
    the nearest start after it too. So nothing is left behind upriver, and a channel goes
    on past the slivers and islets that come and go beside it: the channels beside a long
    island are flown down one side and up the other, the boat switching channel at the
    island's ends (by sections of as many channels, it switched at every change).
    """
    first = np.asarray([t.first for t in tracks_])
    last = np.asarray([t.last for t in tracks_])
    base = first.copy()
    todo = np.ones(len(tracks_), bool)

    def allowed() -> list[int]:
        return np.nonzero(todo & (first <= last[todo].min()))[0].tolist() if todo.any() else []

    def piece(t: int, back: bool) -> tuple[int, int]:
        """The pick range flown, from its first line to its last."""
        if back:
            return int(last[t]), int(first[t])
        todo[t] = False
        stop = int(last[t])
        if todo.any():  # up to the line before another one ends (where the boat may fly that first)
            stop = min(stop, max(int(first[t]), int(last[todo].min()) - 1))
        todo[t] = True
        return int(first[t]), stop

    def entry(t: int, p: int, at: FloatArray) -> tuple[float, int]:
        d = np.hypot(*(chords[t][p - base[t]] - at).T)
        e = int(np.argmin(d))
        return float(d[e]), e

    def leave(t: int, p0: int, p1: int, e: int) -> FloatArray:
        """Where the boat is after lines p0 … p1 of track t, entered at end e of the first."""
        n = abs(p1 - p0) + 1
        return np.asarray(chords[t][p1 - base[t]][1 - e if n % 2 else e], float)

    def take(t: int, p0: int, p1: int) -> tuple[int, int, bool]:
        saved = (int(first[t]), int(last[t]), bool(todo[t]))
        if p1 >= p0 and p1 < last[t]:
            first[t] = p1 + 1
        else:
            todo[t] = False
        return saved

    def undo(t: int, saved: tuple[int, int, bool]) -> None:
        first[t], last[t], todo[t] = saved

    cur = start
    while todo.any():
        best: tuple[float, int, int, int] | None = None
        for t in allowed():
            for back in (False, True):
                p0, p1 = piece(t, back)
                d, e = entry(t, p0, cur)
                out = leave(t, p0, p1, e)
                saved = take(t, p0, p1)
                nxt = [min(entry(u, int(first[u]), out)[0], entry(u, int(last[u]), out)[0]) for u in allowed()]
                undo(t, saved)
                cost = d + (min(nxt) if nxt else 0.0)
                if best is None or cost < best[0] - 1e-9:
                    best = (cost, t, p0, p1)
        assert best is not None
        _, t, p0, p1 = best
        take(t, p0, p1)
        cur = fly(t, p0 - int(base[t]), p1 - int(base[t]))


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
        chans = tracks(sts, picks)
        chords = [np.asarray([_chord(frame, *line) for line in tr.lines]) for tr in chans]
        b = RunBuilder()
        j = 0
        at, step = -2, 1  # the pick of the last line flown, and which way

        def fly(t: int, l0: int, l1: int) -> FloatArray:
            # Islands split the river into channels: each channel gets its own transverse
            # lines (down one, back up the next) instead of detouring round the island on
            # every line; the channels rejoin below the island.
            nonlocal j, at, step
            d = 1 if l1 >= l0 else -1
            p0 = chans[t].first + l0
            # Straight on from the last line to the next cross-section: a turn, else a transit.
            connect = "turn" if b.cur is None or (p0 == at + step and d == step) else "transit"
            for n_l, li in enumerate(range(l0, l1 + d, d)):
                ends = [tuple(e) for e in chords[t][li].tolist()]
                if n_l == 0:
                    j = _nearer_first(b.cur, ends, j)
                b.add(ends if j % 2 == 0 else ends[::-1], "survey", connect="turn" if n_l else connect)
                j += 1
            at, step = chans[t].first + l1, d
            cur = b.cur
            assert cur is not None
            return cur

        tour(chans, chords, np.asarray(frame.start, float), fly)
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs)
