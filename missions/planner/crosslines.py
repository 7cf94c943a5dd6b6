"""Check lines across the main lines (``riverine plan --crosslines PCT``; docs/survey.md, QC).

A surveyor runs crosslines over the main lines to check the soundings against each
other where they cross (``riverine survey qc``). Their total length is PCT % of the
main lines' (S-44 and the USACE/NOAA manuals ask for a few per cent, e.g. 5-8 %).
Each crossline runs bank to bank along one of the reach frame's cross-sections (the
widest free interval of the chord), at stations spread evenly along the centreline;
they are flown after the main lines, from the one nearest the main lines' end, each
entered from the bank where the last ended, with transits routed round land.
"""

from __future__ import annotations

import math

import numpy as np

from missions.errors import BadInputError
from missions.planner.pipeline import PlannedPath
from missions.planner.routing import Router
from missions.river.geo import FloatArray

#: Largest share of the main lines' length flown again as crosslines.
MAX_CROSSLINES_PCT = 50.0


def add_crosslines(path: PlannedPath, pct: float, *, source: str = "command line") -> tuple[PlannedPath, list[int]]:
    """The path with crosslines appended, and the line ids of the crosslines."""
    if not (math.isfinite(pct) and 0 < pct <= MAX_CROSSLINES_PCT):
        raise BadInputError(source, "--crosslines", f"{pct}: expected a percentage > 0 and <= {MAX_CROSSLINES_PCT:g}")
    pts = path.pts
    legs = np.hypot(*np.diff(pts, axis=0).T)
    survey = np.asarray([r == "survey" for r in path.roles[1:]])
    main_m = float(legs[survey].sum())
    frame = path.frame
    chords = []
    for st in frame.stations:
        if not st.intervals:
            continue
        a, b = max(st.intervals, key=lambda iv: iv[1] - iv[0])
        if b - a > 1.0:
            chords.append((st.u_m, np.asarray(st.point(a)), np.asarray(st.point(b))))
    if not chords:
        raise BadInputError(source, "--crosslines", "no cross-section of the reach has free water for a crossline")
    mean_len = float(np.mean([np.hypot(*(q - p)) for _, p, q in chords]))
    n = max(1, min(len(chords), int(round(pct / 100.0 * main_m / max(mean_len, 1e-9)))))
    # Evenly along the centreline, clear of the ends.
    u = np.asarray([c[0] for c in chords])
    targets = np.linspace(u.min(), u.max(), n + 2)[1:-1]
    picked = sorted({int(np.argmin(np.abs(u - t))) for t in targets})
    sel = [chords[i] for i in picked]
    end = pts[-1]
    if np.hypot(*(sel[-1][1] - end)) < np.hypot(*(sel[0][1] - end)):
        sel = sel[::-1]
    router = Router(frame.free, frame.free_check)
    out_pts = [pts]
    roles = list(path.roles)
    lines = list(path.lines)
    next_id = max((ln for ln in path.lines if ln is not None), default=-1) + 1
    ids = []
    here = end
    for k, (_, p, q) in enumerate(sel):
        if np.hypot(*(q - here)) < np.hypot(*(p - here)):
            p, q = q, p
        transit, _ = router.legalise(np.vstack([here, p]))
        out_pts.append(transit[1:])
        roles.extend(["transit"] * (len(transit) - 1))
        lines.extend([None] * (len(transit) - 1))
        n_seg = max(1, int(math.ceil(float(np.hypot(*(q - p))) / 20.0)))
        run = np.linspace(p, q, n_seg + 1)
        line, _ = router.legalise(run)
        out_pts.append(line[1:])
        roles.extend(["survey"] * (len(line) - 1))
        lines.extend([next_id + k] * (len(line) - 1))
        ids.append(next_id + k)
        here = line[-1]
    allpts: FloatArray = np.vstack(out_pts)
    keep = np.ones(len(allpts), bool)
    keep[1:] = np.any(np.abs(np.diff(allpts, axis=0)) > 1e-6, axis=1)
    new = PlannedPath(allpts[keep], [r for r, kk in zip(roles, keep, strict=True) if kk],
                      [ln for ln, kk in zip(lines, keep, strict=True) if kk], frame, path.clusters,
                      list(path.warnings))
    return new, ids
