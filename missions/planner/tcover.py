"""T-Cover: transverse lawn-mower lines, perpendicular to the banks, following the meanders.

Cross-sections come from a fine station grid. Each channel (a free interval followed
down the stations, :func:`channel_lines`) puts its next line at the farthest
cross-section whose ends and middle are all within s of its previous line's, so no gap
along either bank exceeds the spacing on bends. :func:`tour` orders the channels' lines:
down one channel beside an island and back up the next, nothing left behind upriver.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from missions.planner.base import PlanParams, Proposal, RunBuilder, middle_points
from missions.planner.frame import ReachFrame, Station
from missions.river.geo import FloatArray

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

#: A channel that ends before the reach does (a sliver behind a bar, a channel beside an
#: island) gets a last line there unless its last line's gap to the end is under this
#: fraction of the gap allowed (that line's footprint reaches it). Measured 0.5 / 0.7 / 1.0:
#: Vistula 1.116 / 1.118 / 1.112 × ideal at 99.65 / 99.64 / 99.59 % covered, Thames
#: 1.137 / 1.136 / 1.136 at 99.69 / 99.68 / 99.66 %, Roanoke 1.173 / 1.172 / 1.172 at
#: 99.17 %.
END_GAP = 0.5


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


Vec = tuple[float, ...]


@dataclass
class _Channel:
    """A channel being followed down the stations, and its lines so far."""

    pos: list[float]  # station index (+ φ) of each line
    chords: list[Vec]  # their ends (x0, y0, x1, y1)
    ref: tuple[Vec, Vec, float]  # the last line: ends and middle (6), tangent, the gap it allows
    at: tuple[int, Vec, Vec, float]  # the last station: i, ends and middle, tangent, gap allowed
    branched: int = -1  # the last station a channel branched off it at


def _gap(ref: tuple[Vec, Vec, float], e: Vec) -> float:
    """The largest gap (m) from line ``ref`` to the ends and middle ``e``, across the line."""
    r, (tx, ty), _ = ref
    return max(abs((e[0] - r[0]) * tx + (e[1] - r[1]) * ty), abs((e[2] - r[2]) * tx + (e[3] - r[3]) * ty),
               abs((e[4] - r[4]) * tx + (e[5] - r[5]) * ty))


def _overlap_pairs(a: Station, b: Station) -> FloatArray:
    if len(a.intervals) == 1 and len(b.intervals) == 1:  # most stations: one channel to one
        return np.ones((1, 1))
    return _overlaps(a, b)


def channel_lines(free_check: shapely.Geometry, sts: list[Station],
                  spacing_m: float) -> tuple[list[FloatArray], list[FloatArray]]:
    """Every channel's lines: where they are (station index + φ, ascending) and their ends (n × 2 × 2).

    A channel keeps its track down the stations while it goes on (its free interval
    overlaps most the next station's interval that overlaps it most, and back); a sliver
    between a bar and the bank, or an islet splitting a channel, starts a channel of its
    own without ending the others'. Each channel puts its next line where the largest gap
    to its previous one — at the channel's two ends and middle (the centreline's point on
    a single-channel cross-section), measured across the previous line — reaches
    GAP_FRACTION·s (… GAP_FRACTION_LONG·s on long lines), interpolated between stations.
    So beside islands each channel spaces its lines by its own banks: with one set of
    cross-sections for all channels, the largest gap of the river's outer banks and
    centreline set them, and lines beside the Vistula's islands were 8.8 m apart on average
    at s = 10 (9.4 m elsewhere). A channel that branches off takes on its parent's last
    line (that line spans it); one that ends gets a last line unless a branch goes on from
    it or its last line's footprint reaches the end (END_GAP); at the reach's ends, lines
    at the first and last cross-sections.
    """

    def frac(length: float) -> float:
        w = length / (LONG_LINE_SPACINGS * spacing_m)
        return GAP_FRACTION + (GAP_FRACTION_LONG - GAP_FRACTION) * min(max(w - 1.0, 0.0), 1.0)

    def place(ch: _Channel, i: int, phi: float, e1: Vec, t1: Vec) -> None:
        """A line at station i + φ, between ``ch.at`` (station i) and (e1, t1) at i + 1."""
        _, e0, t0, s0 = ch.at
        chord, e, t = e0[:4], e0, t0
        if phi:
            e = tuple(x + phi * (y - x) for x, y in zip(e0, e1, strict=True))
            # The ends lie on the free water's edge; a hair outside is legal: inside
            # the (prepared) legal region, which is the free water grown by INSET_M.
            if bool(np.all(shapely.contains_xy(free_check, [e[0], e[2]], [e[1], e[3]]))):
                chord = e[:4]
            tx, ty = t0[0] + phi * (t1[0] - t0[0]), t0[1] + phi * (t1[1] - t0[1])
            n = max(math.hypot(tx, ty), 1e-12)
            t = (tx / n, ty / n)
        ch.pos.append(i + phi)
        ch.chords.append(chord)
        ch.ref = (e, t, s0)

    out_pos: list[FloatArray] = []
    out_chords: list[FloatArray] = []

    def close(ch: _Channel, station: int) -> None:
        """The channel ends after its station ``ch.at`` (``station``: the one it is gone at)."""
        i, e, t, _ = ch.at
        # At the reach's end a last line, as the first one at its start.
        need = station == len(sts) or _gap(ch.ref, e) > END_GAP * ch.ref[2]
        if ch.branched != station and (not ch.pos or ch.pos[-1] != i) and need:
            place(ch, i, 0.0, e, t)
        if ch.pos:
            out_pos.append(np.asarray(ch.pos, float))
            out_chords.append(np.asarray(ch.chords, float).reshape(-1, 2, 2))

    open_: list[_Channel] = []
    prev: Station | None = None
    for i, st in enumerate(sts):
        (cx, cy), (nx, ny) = st.centre, st.normal
        tan = (ny, -nx)
        here: list[tuple[Vec, float]] = []
        for a, b in st.intervals:
            m = (0.0, 0.0) if len(st.intervals) == 1 else ((a + b) / 2.0,) * 2
            here.append(((cx + a * nx, cy + a * ny, cx + b * nx, cy + b * ny, cx + m[0] * nx, cy + m[1] * ny),
                         spacing_m * frac(b - a)))
        nxt: list[_Channel | None] = [None] * len(here)
        parents: list[_Channel | None] = [None] * len(here)
        if prev is not None:
            ov = _overlap_pairs(prev, st)
            best_next, best_prev = ov.argmax(axis=1), ov.argmax(axis=0)
            for k in range(len(here)):
                if ov[int(best_prev[k]), k] > 0:
                    parents[k] = open_[int(best_prev[k])]
            for a_, was in enumerate(open_):
                k = int(best_next[a_])
                if ov[a_, k] > 0 and int(best_prev[k]) == a_:
                    nxt[k] = was
        for k, (e, s_k) in enumerate(here):
            ch = nxt[k]
            if ch is not None:  # goes on: a line where the gap from its last one reaches s
                g = _gap(ch.ref, e)
                if g > ch.ref[2]:
                    gj = _gap(ch.ref, ch.at[1])
                    phi = min(max((ch.ref[2] - gj) / (g - gj), 0.0), 0.999) if g > gj else 0.0
                    place(ch, i - 1, phi, e, tan)
                ch.at = (i, e, tan, s_k)
                if _gap(ch.ref, e) > ch.ref[2]:
                    place(ch, i, 0.0, e, tan)
        for k, (e, s_k) in enumerate(here):  # then the new ones, from their parents' lines so far
            if nxt[k] is not None:
                continue
            parent = parents[k]
            new = _Channel([], [], (e, tan, s_k), (i, e, tan, s_k))
            if parent is None:
                place(new, i, 0.0, e, tan)
            else:  # branches off: the parent's last line goes on here
                parent.branched = i
                new.ref = parent.ref
                if _gap(new.ref, e) > new.ref[2]:
                    place(new, i, 0.0, e, tan)
            nxt[k] = new
        for was in open_:
            if all(was is not n for n in nxt):
                close(was, i)
        open_ = [n for n in nxt if n is not None]
        prev = st
    for was in open_:
        close(was, len(sts))
    order = sorted(range(len(out_pos)), key=lambda n: (float(out_pos[n][0]), float(out_pos[n][-1])))
    return [out_pos[n] for n in order], [out_chords[n] for n in order]


def tour(pos: list[FloatArray], chords: list[FloatArray], start: FloatArray,
         fly: Callable[[int, int, int], FloatArray]) -> None:
    """Fly every line of every channel once: ``fly(t, a, b)`` flies lines a to b (inclusive,
    backwards if b < a) of channel t and returns where the boat is then.

    ``pos[t]``: where channel t's lines are along the river (station index, ascending);
    ``chords[t]``: their ends (n × 2 × 2). The boat may fly a channel that starts no
    further down than every channel not yet flown ends (or whose next line is the one
    after that end), from its first or its last line not yet flown; downriver, it stops
    before the line where another channel not yet flown ends. Of those, it flies the one
    whose first line is nearest, counting the way on to the nearest one after it too
    (straight-line distances). So nothing is left behind upriver, and a channel goes on
    past the slivers and islets that come and go beside it: the channels beside a long
    island are flown down one side and up the other, the boat switching channel at the
    island's ends. (By sections of as many channels at each cross-section it switched at
    every change: on the Vistula the chords beside long islands flicker between 2 and 5
    intervals with slivers between bars and the bank, and each short section sent the
    boat round an island's tip, ~1 km.)
    """
    lo = np.zeros(len(pos), int)  # the first line not yet flown
    hi = np.asarray([len(u) - 1 for u in pos])  # the last
    todo = np.ones(len(pos), bool)

    def u_first(t: int) -> float:
        return float(pos[t][lo[t]])

    def u_last(t: int) -> float:
        return float(pos[t][hi[t]])

    def allowed() -> list[int]:
        ts = np.nonzero(todo)[0].tolist()
        if not ts:
            return []
        m = min(u_last(t) for t in ts)
        # A track under way may fly its next line past m: the line after its last one.
        return [t for t in ts if u_first(t) <= m or (lo[t] and pos[t][lo[t] - 1] <= m)]

    def piece(t: int, back: bool) -> tuple[int, int]:
        """The lines flown, from the first to the last."""
        if back:
            return int(hi[t]), int(lo[t])
        others = [u_last(v) for v in np.nonzero(todo)[0].tolist() if v != t]
        stop = int(hi[t])
        if others:  # up to the line before another one ends (where the boat may fly that first)
            stop = min(stop, max(int(lo[t]), int(np.searchsorted(pos[t], min(others))) - 1))
        return int(lo[t]), stop

    def entry(t: int, line: int, at: FloatArray) -> tuple[float, int]:
        q = chords[t][line]
        d = np.hypot(*(q - at).T)
        e = int(np.argmin(d))
        return float(d[e]), e

    def leave(t: int, l0: int, l1: int, e: int) -> FloatArray:
        """Where the boat is after lines l0 … l1 of track t, entered at end e of the first."""
        n = abs(l1 - l0) + 1
        return np.asarray(chords[t][l1][1 - e if n % 2 else e], float)

    def take(t: int, l0: int, l1: int) -> tuple[int, int, bool]:
        saved = (int(lo[t]), int(hi[t]), bool(todo[t]))
        if l1 >= l0 and l1 < hi[t]:
            lo[t] = l1 + 1
        else:
            todo[t] = False
        return saved

    def undo(t: int, saved: tuple[int, int, bool]) -> None:
        lo[t], hi[t], todo[t] = saved

    cur = start
    while todo.any():
        best: tuple[float, int, int, int] | None = None
        for t in allowed():
            for back in (False, True):
                l0, l1 = piece(t, back)
                d, e = entry(t, l0, cur)
                out = leave(t, l0, l1, e)
                saved = take(t, l0, l1)
                nxt = [min(entry(v, int(lo[v]), out)[0], entry(v, int(hi[v]), out)[0]) for v in allowed()]
                undo(t, saved)
                cost = d + (min(nxt) if nxt else 0.0)
                if best is None or cost < best[0] - 1e-9:
                    best = (cost, t, l0, l1)
        assert best is not None
        _, t, l0, l1 = best
        take(t, l0, l1)
        cur = fly(t, l0, l1)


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
        pos, chords = channel_lines(frame.free_check, sts, params.spacing_m)
        b = RunBuilder()
        j = 0
        last: tuple[int, int, int] = (-1, -2, 1)  # track, line, direction of the last line flown

        def fly(t: int, l0: int, l1: int) -> FloatArray:
            # Islands split the river into channels: each channel gets its own transverse
            # lines (down one, back up the next) instead of detouring round the island on
            # every line; the channels rejoin below the island.
            nonlocal j, last
            d = 1 if l1 >= l0 else -1
            for n_l, li in enumerate(range(l0, l1 + d, d)):
                ends = [(float(x), float(y)) for x, y in chords[t][li]]
                connect = "turn"
                if n_l == 0:
                    j = _nearer_first(b.cur, ends, j)
                    # On along the same channel, or to a line as near as the next one: a turn.
                    near = b.cur is None or float(np.hypot(*(np.asarray(ends[j % 2]) - b.cur))) <= 2.0 * params.spacing_m
                    connect = "turn" if near or last == (t, l0 - d, d) else "transit"
                b.add(ends if j % 2 == 0 else ends[::-1], "survey", connect=connect)
                j += 1
            last = (t, l1, d)
            cur = b.cur
            assert cur is not None
            return cur

        tour(pos, chords, np.asarray(frame.start, float), fly)
        if params.end_behaviour == "return":
            b.add(middle_points(sts[::-1]), "transit")
        return Proposal(b.runs)
