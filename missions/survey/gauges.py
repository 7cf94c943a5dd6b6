"""Water-level gauges: read their CSVs, interpolate in time and along the river.

File format (docs/survey.md; written by the simulator, and by hand from a gauge's
own export)::

    # gauge: NAME, lat, lon[, chainage_m]
    time,level_m
    2026-06-01T10:00:00+02:00,101.234

Time is ISO 8601 with a zone (a time without one is refused: a gauge in local time
read as UTC moves the stage by hours). Level on the vertical datum, metres.

Refused (``SurveyInputError``, naming file, line and value): no header, a time
without a zone or not a time, a level not a number, times out of order or repeated,
a sounding outside the gauge's record. Warned (and listed): a gap longer than
``max_gap_s`` between readings (the level is interpolated across it), a jump between
consecutive readings larger than ``max_jump_m``.

Along the river, each sounding's level is interpolated linearly in chainage between
the two gauges either side of it (and extrapolated with the end pair's slope beyond
the outer gauges, with a warning when that is farther than a tenth of their spacing),
so a slope between gauges is honoured; with one gauge the level is the same
everywhere. Chainage is the distance along a centreline (the reach's medial axis
from ``missions.river.medial`` when the plan's water is known, else the straight line
through the gauges).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString

from missions.survey.errors import SurveyInputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Default longest gap between readings interpolated without a warning (s).
MAX_GAP_S = 3600.0
#: Default largest change between consecutive readings without a warning (m).
MAX_JUMP_M = 0.25


@dataclass(frozen=True, slots=True)
class Gauge:
    name: str
    source: str
    latitude: float
    longitude: float
    chainage_m: float | None  # given in the file's header, else computed
    t_ns: IntArray
    level_m: FloatArray
    lines: IntArray  # each reading's line number in the file (1-based)

    def level_at(self, t_ns: IntArray) -> FloatArray:
        """Level at each time, linear between readings; outside the record: error."""
        t = np.asarray(t_ns, np.int64)
        if len(t) and (t.min() < self.t_ns[0] or t.max() > self.t_ns[-1]):
            bad = t[(t < self.t_ns[0]) | (t > self.t_ns[-1])]
            raise SurveyInputError(
                f"{self.source}: gauge {self.name!r} reads from {_iso(self.t_ns[0])} to {_iso(self.t_ns[-1])}; "
                f"{len(bad)} sounding(s) fall outside it (first at {_iso(int(bad[0]))}): the level is not "
                "extrapolated in time"
            )
        base = self.t_ns[0]
        out: FloatArray = np.interp((t - base).astype(float), (self.t_ns - base).astype(float), self.level_m)
        return out


def _iso(t_ns: int) -> str:
    from datetime import UTC

    return datetime.fromtimestamp(int(t_ns) / 1e9, UTC).isoformat(timespec="seconds")


def read_gauge(
    path: str | os.PathLike[str], *, max_gap_s: float = MAX_GAP_S, max_jump_m: float = MAX_JUMP_M
) -> tuple[Gauge, list[str]]:
    """One gauge CSV, and the warnings about it."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise SurveyInputError(f"{p}: no such gauge file") from err
    except UnicodeDecodeError as err:
        raise SurveyInputError(f"{p}: not a UTF-8 text file ({err})") from err
    rows = text.splitlines()
    name: str | None = None
    lat = lon = float("nan")
    chain: float | None = None
    t: list[int] = []
    lv: list[float] = []
    ln: list[int] = []
    header_seen = False
    for i, raw in enumerate(rows, start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            body = line[1:].strip()
            if body.lower().startswith("gauge:"):
                parts = [v.strip() for v in body.split(":", 1)[1].split(",")]
                if len(parts) not in (3, 4):
                    raise SurveyInputError(
                        f"{p}:{i}: gauge header: expected '# gauge: NAME, lat, lon[, chainage_m]', got {raw!r}"
                    )
                try:
                    lat, lon = float(parts[1]), float(parts[2])
                    chain = float(parts[3]) if len(parts) == 4 else None
                except ValueError as err:
                    raise SurveyInputError(f"{p}:{i}: gauge header: {err} in {raw!r}") from err
                if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    raise SurveyInputError(f"{p}:{i}: gauge header: ({lat}, {lon}) is not a lat, lon")
                name = parts[0]
            continue
        if not header_seen:
            cols = [c.strip().lower() for c in line.split(",")]
            if cols[:2] != ["time", "level_m"]:
                raise SurveyInputError(f"{p}:{i}: expected the column header 'time,level_m', got {raw!r}")
            header_seen = True
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < 2:
            raise SurveyInputError(f"{p}:{i}: expected 'time,level_m', got {raw!r}")
        try:
            dt = datetime.fromisoformat(cells[0])
        except ValueError as err:
            raise SurveyInputError(f"{p}:{i}: time {cells[0]!r} is not an ISO 8601 time") from err
        if dt.tzinfo is None or dt.utcoffset() is None:
            raise SurveyInputError(
                f"{p}:{i}: time {cells[0]!r} has no zone (write it as e.g. {cells[0]}+00:00 or {cells[0]}Z)"
            )
        try:
            level = float(cells[1])
        except ValueError as err:
            raise SurveyInputError(f"{p}:{i}: level_m {cells[1]!r} is not a number") from err
        if not np.isfinite(level):
            raise SurveyInputError(f"{p}:{i}: level_m {cells[1]!r} is not a finite number")
        tn = int(round(dt.timestamp() * 1e6)) * 1000
        if t and tn == t[-1]:
            raise SurveyInputError(f"{p}:{i}: time {cells[0]} repeats line {ln[-1]}'s")
        if t and tn < t[-1]:
            raise SurveyInputError(
                f"{p}:{i}: time {cells[0]} is before line {ln[-1]}'s ({_iso(t[-1])}): times must increase"
            )
        t.append(tn)
        lv.append(level)
        ln.append(i)
    if name is None:
        raise SurveyInputError(f"{p}: no '# gauge: NAME, lat, lon[, chainage_m]' header line")
    if len(t) < 2:
        raise SurveyInputError(f"{p}: gauge {name!r} has {len(t)} reading(s); at least 2 are needed")
    ta = np.asarray(t, np.int64)
    la = np.asarray(lv, float)
    na = np.asarray(ln, np.int64)
    warnings: list[str] = []
    dts = np.diff(ta) / 1e9
    for k in np.flatnonzero(dts > max_gap_s):
        warnings.append(
            f"{p}:{na[k + 1]}: gap of {dts[k] / 60:.0f} min after line {na[k]} ({_iso(ta[k])} to "
            f"{_iso(ta[k + 1])}); the level is interpolated linearly across it"
        )
    jumps = np.abs(np.diff(la))
    for k in np.flatnonzero(jumps > max_jump_m):
        warnings.append(
            f"{p}:{na[k + 1]}: level jumps {la[k + 1] - la[k]:+.3f} m from line {na[k]} ({la[k]:.3f} m) to "
            f"{la[k + 1]:.3f} m (more than {max_jump_m:g} m): check the gauge"
        )
    return Gauge(name, str(p), lat, lon, chain, ta, la, na), warnings


def chainage(centreline: LineString, x: FloatArray, y: FloatArray) -> FloatArray:
    """Distance along ``centreline`` of each point's nearest point on it (m).

    The line is extended 10 km at both ends along its end directions, so points beyond
    its ends get chainages below 0 or beyond its length (not clamped to the ends).
    """
    c = np.asarray(centreline.coords, float)
    ext = 10_000.0
    d0 = c[0] - c[1]
    d1 = c[-1] - c[-2]
    d0 /= max(float(np.hypot(*d0)), 1e-9)
    d1 /= max(float(np.hypot(*d1)), 1e-9)
    line = LineString(np.vstack([c[0] + ext * d0, c, c[-1] + ext * d1]))
    out: FloatArray = shapely.line_locate_point(line, shapely.points(np.asarray(x, float), np.asarray(y, float))) - ext
    return out


def level_at(
    gauges: list[Gauge], gauge_chainage_m: FloatArray, t_ns: IntArray, chainage_m: FloatArray
) -> tuple[FloatArray, list[str]]:
    """Water level at each sounding: in time per gauge, then linearly along chainage."""
    if not gauges:
        raise SurveyInputError("no gauge given")
    ch = np.asarray(gauge_chainage_m, float)
    order = np.argsort(ch)
    ch = ch[order]
    g = [gauges[i] for i in order]
    levels = np.vstack([gg.level_at(t_ns) for gg in g])  # (gauges, n)
    warnings: list[str] = []
    if len(g) == 1:
        return levels[0], warnings
    if np.any(np.diff(ch) < 1.0):
        raise SurveyInputError(
            f"gauges {', '.join(repr(x.name) for x in g)} sit at chainages {np.round(ch, 1).tolist()} m: "
            "two gauges at one place give no slope"
        )
    c = np.asarray(chainage_m, float)
    j = np.clip(np.searchsorted(ch, c) - 1, 0, len(ch) - 2)
    w = (c - ch[j]) / (ch[j + 1] - ch[j])
    cols = np.arange(len(c))
    out = levels[j, cols] * (1 - w) + levels[j + 1, cols] * w
    span = ch[-1] - ch[0]
    beyond = np.maximum(ch[0] - c, c - ch[-1])
    if len(c) and beyond.max() > 0.1 * span:
        warnings.append(
            f"soundings up to {beyond.max():.0f} m beyond the outer gauges ({g[0].name!r} at {ch[0]:.0f} m, "
            f"{g[-1].name!r} at {ch[-1]:.0f} m): the level there is extrapolated with the gauges' slope"
        )
    return out, warnings
