"""The size of a plan, estimated from the map and the parameters before anything is built.

A spacing of 0.01 m on a 30 km reach asks for millions of cross-sections and passes:
the planner used to try (4 GB and growing after 36 s; 1e-9 m ended in a 65 TiB
allocation). :func:`check_budget` estimates the work from the water's area and outline
(passes × length / station step) and refuses, with the estimate and the limit, what
would not fit in ~10 s and ~1.5 GB on a laptop (a Raspberry Pi 4 takes ~3× as long).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from shapely.geometry import Polygon

from missions.errors import BadInputError
from missions.planner.base import PatternStrategy, PlanParams

#: Most candidate points (passes × cross-sections) a plan may ask for. Measured on the
#: Roanoke reach (1.03 km², L-Cover): 2.6e5 points plan in 8 s within 180 MB, 1.0e6 in
#: 21 s within 470 MB (x86-64, 2 busy cores): ~20 us and ~330 B per point.
MAX_WORK_POINTS = 400_000
#: Most cross-sections (stations) along the reach: the frame holds one chord each.
MAX_STATIONS = 200_000
#: Memory per candidate point and the planner's own, for the estimate in the message.
BYTES_PER_POINT = 330
BASE_BYTES = 140 * 2**20


@dataclass(frozen=True)
class WorkEstimate:
    """What a spacing asks for on a map (all figures estimates)."""

    length_m: float  # along the reach (half the outline)
    width_m: float  # typical (2 × area / outline)
    passes: float  # bank to bank at the spacing
    station_step_m: float
    stations: float
    points: float  # passes × stations (L-Cover, T-Cover); stations (Z-Cover)

    @property
    def survey_km(self) -> float:
        return self.passes * self.length_m / 1000.0

    @property
    def memory_mb(self) -> float:
        return (BASE_BYTES + self.points * BYTES_PER_POINT) / 2**20

    def fits(self) -> bool:
        return self.points <= MAX_WORK_POINTS and self.stations <= MAX_STATIONS


def estimate(water: Polygon, pattern: str, params: PlanParams, strategy: PatternStrategy) -> WorkEstimate:
    """The work ``params`` ask for on ``water`` (local metres), from its area and outline only."""
    area = float(water.area)
    length = max(float(water.length) / 2.0, 1.0)
    width = area / length
    step = float(strategy.station_step_m(params))
    passes = max(width / params.spacing_m, 1.0)
    stations = length / step
    # Z-Cover crosses bank to bank once per triangle: its work grows with the stations only.
    points = stations if pattern.startswith("zcover") else passes * stations
    return WorkEstimate(length, width, passes, step, stations, points)


def _smallest_spacing(water: Polygon, pattern: str, params: PlanParams, strategy: PatternStrategy) -> float:
    """The smallest spacing (to 2 significant figures, rounded up) whose work fits."""
    lo, hi = params.spacing_m, max(params.spacing_m, 1.0)
    while not estimate(water, pattern, replace(params, spacing_m=hi), strategy).fits() and hi < 1e6:
        hi *= 2.0
    for _ in range(60):
        mid = math.sqrt(lo * hi) if lo > 0 else hi / 2.0
        if estimate(water, pattern, replace(params, spacing_m=mid), strategy).fits():
            hi = mid
        else:
            lo = mid
    digits = 1 - int(math.floor(math.log10(hi)))
    return float(math.ceil(hi * 10**digits) / 10**digits)


def check_budget(water: Polygon, pattern: str, params: PlanParams, strategy: PatternStrategy,
                 source: str) -> WorkEstimate:
    """Refuse (``BadInputError``, exit 2) a plan too big to build, before building any of it."""
    est = estimate(water, pattern, params, strategy)
    if est.fits():
        return est
    field = "spacing_m"
    if params.delta_w_m is not None and pattern == "lcover" and params.delta_w_m < params.spacing_m:
        field = "delta_w_m"  # the cross-sections asked for, not the passes
    what = (f"about {est.points:,.0f} candidate waypoints ({est.passes:,.0f} passes x "
            f"{est.stations:,.0f} cross-sections {est.station_step_m:g} m apart over "
            f"{est.length_m / 1000:.1f} km; {est.survey_km:,.0f} km of survey; ~{est.memory_mb:,.0f} MB)")
    limit = f"at most {MAX_WORK_POINTS:,} candidate waypoints and {MAX_STATIONS:,} cross-sections"
    hint = ""
    if field == "spacing_m":
        hint = f"; at least {_smallest_spacing(water, pattern, params, strategy):g} m fits this map"
    value = params.delta_w_m if field == "delta_w_m" else params.spacing_m
    raise BadInputError(source, field, f"{value:g} m asks for {what}; {limit}{hint} (or cut the reach shorter)")
