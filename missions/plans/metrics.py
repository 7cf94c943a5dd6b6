"""Plan metrics: coverage, return path, length, turns and segment spread.

- covered_area_pct: the footprint (width ``footprint_m``) swept along the whole
  path, clipped to the water, over the water's area.
- covered_reachable_pct: the same over the *reachable* water, i.e. what a
  footprint can sweep while the boat keeps the margin (water ∩ (water minus
  margin) grown by half the footprint).
- return_path_pct: the distance through the water from the path's end back to
  v_s, over the whole trip (path + return), × 100. It is 0 for a plan that
  ends at v_s.
- turns_over_30deg, total_turning_deg: heading changes at waypoints.
- segment_length_*: legs between consecutive waypoints.
- waypoints_per_km, turning_deg_per_km: mission items and heading change per km of path
  (how hard the autopilot steers: every waypoint is a heading change for ArduPilot).
- line_turning_deg_per_km: heading change at waypoints between two survey legs (on the
  lines, not at their ends), per km of survey: the weaving the autopilot does while the
  sensor records. turning_deg_per_km also counts the turns between lines (an L-Cover
  U-turn is 180° however it is flown) and round land.
- ideal_length_m: water area / footprint, the length a boat sweeping the footprint
  without overlap or turns would need; path_to_ideal = path_length_m / ideal_length_m.
- bound_length_m, path_to_bound: the pattern's own lower bound of path length on this
  map (missions/planner/bounds.py; 0 when unknown) and the path over it.
- predicted_time_s: the survey's time from the first waypoint to the last under the plan's
  current at its boat speed (missions/planner/timing.py); time_bound_s: the pattern's lower
  bound of it (bounds.time_bound_s, no turns); time_to_bound: the one over the other.
- time_lower_bound_s, time_to_lower_bound (L-Cover under a current; 0 otherwise): the strict
  lower bound of any L-Cover plan's time on this reach (timebound.lcover_time_lower_s: any
  lane count and places coverage allows, turns at zero) and the plan's time over it.
- overlap_pct: swept more than once, (path length × footprint − swept area) over the
  swept area (swept area = the footprint along the path, unclipped), × 100.

:func:`uturn_widths` (not a Metrics field: plan files keep their metrics) gives the width
of every U-turn: a boat with turning radius R needs 2·R across to turn without swinging
wide over the neighbouring lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from missions.river.geo import FloatArray
from missions.river.medial import MedialGraph, water_distance_m


@dataclass(frozen=True)
class Metrics:
    covered_area_pct: float
    covered_reachable_pct: float
    return_path_pct: float
    return_path_m: float
    path_length_m: float
    survey_length_m: float
    transit_length_m: float
    turn_length_m: float
    turns_over_30deg: int
    total_turning_deg: float
    segment_length_mean_m: float
    segment_length_sd_m: float
    segment_length_max_m: float
    waypoints: int
    waypoints_per_km: float = 0.0
    turning_deg_per_km: float = 0.0
    ideal_length_m: float = 0.0
    path_to_ideal: float = 0.0
    overlap_pct: float = 0.0
    line_turning_deg_per_km: float = 0.0
    bound_length_m: float = 0.0
    path_to_bound: float = 0.0
    predicted_time_s: float = 0.0
    time_bound_s: float = 0.0
    time_to_bound: float = 0.0
    time_lower_bound_s: float = 0.0
    time_to_lower_bound: float = 0.0

    def to_json(self) -> dict[str, float | int]:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def compute(pts: FloatArray, roles: list[str], water: Polygon, *, footprint_m: float, margin_m: float,
            start: tuple[float, float], graph: MedialGraph | None = None, bound_m: float = 0.0) -> Metrics:
    """Metrics of a path (local metres) over a water polygon (local metres)."""
    seg = np.hypot(*np.diff(pts, axis=0).T) if len(pts) > 1 else np.zeros(0)
    role_arr = np.asarray(roles[1:])
    path_len = float(seg.sum())
    survey = float(seg[role_arr == "survey"].sum())
    turn = float(seg[role_arr == "turn"].sum())
    line = LineString(pts) if len(pts) > 1 else LineString([pts[0], pts[0]])
    swept = line.buffer(footprint_m / 2.0, quad_segs=4)
    water_area = water.area
    covered = shapely.intersection(swept, water).area
    free = water.buffer(-margin_m) if margin_m > 0 else water
    reachable = shapely.intersection(free.buffer(footprint_m / 2.0, quad_segs=4), water)
    cov_reach = shapely.intersection(swept, reachable).area
    end = (float(pts[-1, 0]), float(pts[-1, 1]))
    ret = water_distance_m(water, end, start, graph)
    # Heading changes at interior waypoints, skipping zero-length legs.
    nz = seg > 1e-6
    d = np.diff(pts, axis=0)[nz]
    head = np.arctan2(d[:, 1], d[:, 0])
    turn_deg = np.degrees(np.abs((np.diff(head) + np.pi) % (2 * np.pi) - np.pi)) if len(head) > 1 else np.zeros(0)
    s = seg[nz]
    km = max(path_len / 1000.0, 1e-9)
    leg_role = role_arr[nz]
    on_line = (leg_role[:-1] == "survey") & (leg_role[1:] == "survey") if len(turn_deg) else np.zeros(0, bool)
    ideal = water_area / footprint_m
    swept_area = max(swept.area, 1e-9)
    return Metrics(
        covered_area_pct=100.0 * covered / water_area,
        covered_reachable_pct=100.0 * cov_reach / max(reachable.area, 1e-9),
        return_path_pct=100.0 * ret / max(path_len + ret, 1e-9),
        return_path_m=ret,
        path_length_m=path_len,
        survey_length_m=survey,
        transit_length_m=path_len - survey,
        turn_length_m=turn,
        turns_over_30deg=int((turn_deg > 30.0).sum()),
        total_turning_deg=float(turn_deg.sum()),
        segment_length_mean_m=float(s.mean()) if len(s) else 0.0,
        segment_length_sd_m=float(s.std()) if len(s) else 0.0,
        segment_length_max_m=float(s.max()) if len(s) else 0.0,
        waypoints=len(pts),
        waypoints_per_km=len(pts) / km,
        turning_deg_per_km=float(turn_deg.sum()) / km,
        ideal_length_m=ideal,
        path_to_ideal=path_len / max(ideal, 1e-9),
        overlap_pct=100.0 * max(0.0, path_len * footprint_m - swept_area) / swept_area,
        line_turning_deg_per_km=float(turn_deg[on_line].sum()) / max(survey / 1000.0, 1e-9),
        bound_length_m=bound_m,
        path_to_bound=path_len / bound_m if bound_m > 0 else 0.0,
    )


def with_times(m: Metrics, predicted_s: float, bound_s: float, lower_s: float = 0.0) -> Metrics:
    """``m`` with the time model's figures; ``lower_s``: the strict bound of any L-Cover plan's
    time (0: none)."""
    from dataclasses import replace

    return replace(m, predicted_time_s=predicted_s, time_bound_s=bound_s,
                   time_to_bound=predicted_s / bound_s if bound_s > 0 else 0.0,
                   time_lower_bound_s=lower_s, time_to_lower_bound=predicted_s / lower_s if lower_s > 0 else 0.0)


#: Survey legs either side of a turn whose headings differ by more than this make a U-turn.
UTURN_MIN_DEG = 120.0


def uturn_widths(pts: FloatArray, roles: list[str]) -> FloatArray:
    """Widths (metres) of the path's U-turns: a run of ``turn`` legs between two survey legs
    whose headings differ by over UTURN_MIN_DEG; the width is the distance across, from the
    last survey waypoint before to the first after."""
    out: list[float] = []
    leg = np.asarray(roles[1:])
    d = np.diff(pts, axis=0)
    k = 0
    n = len(leg)
    while k < n:
        if leg[k] != "turn":
            k += 1
            continue
        j = k
        while j < n and leg[j] == "turn":
            j += 1
        if k > 0 and j < n and leg[k - 1] == "survey" and leg[j] == "survey":
            a, b = d[k - 1], d[j]
            cos = float(a @ b) / max(float(np.hypot(*a) * np.hypot(*b)), 1e-12)
            if cos < np.cos(np.radians(UTURN_MIN_DEG)):
                out.append(float(np.hypot(*(pts[j] - pts[k]))))
        k = j
    return np.asarray(out, float)
