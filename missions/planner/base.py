"""Parameters, runs of waypoints, and the strategy interface every pattern implements."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from missions.errors import BadInputError
from missions.planner.frame import ReachFrame, Station
from missions.river.geo import FloatArray

PATTERNS = ("lcover", "zcover", "zcover-fixed", "tcover")
#: Smallest spacing, footprint and cross-section step (m): a single-beam sounder's
#: footprint is decimetres even in shallow water; below this a plan "covers" 0 %.
MIN_SPACING_M = 0.1
#: Most Z-Cover rays per step (one per degree of a quarter turn).
MAX_RAYS = 90
END_BEHAVIOURS = ("far_end", "return")


@dataclass(frozen=True)
class PlanParams:
    """Everything a pattern needs; defaults are the documented ones (docs/planner.md).

    Parameters
    ----------
    spacing_m : s, distance between passes (L-Cover, T-Cover); the sensor scale for Z-Cover.
    footprint_m : swath width for the coverage metric; default s.
    margin_m : keep-out distance from every bank and island.
    end_behaviour : ``"far_end"`` (finish at the far end) or ``"return"`` (finish at v_s).
    delta_w_m : Δw, cross-section spacing for L-Cover width clustering; default min(s, 10).
    min_cluster_m : L-Cover clusters shorter than this merge into a neighbour;
        default max(10·Δw, 2 × typical width).
    z_rays, z_alpha_deg, z_theta0_deg, z_delta_eps : Z-Cover equal triangles: d rays at
        θ0 + iα (defaults 7, 5°, 45°: 45°…75° from the downriver direction) and the
        allowed relative change Δε of the triangle area (default 0.10).
    z_fixed_deg : the fixed-angle baseline's angle (default 45°).
    simplify_m : the cross-track tolerance (default min(1 m, footprint / 10)): waypoints are placed so that the straight legs
        between them stay within this distance (m) of the smooth planned line (legs stay legal).
        Unset, L-Cover's inner passes may take more where their neighbours leave room (inner_tolerance_m).
    capacity : the autopilot's mission capacity, home included (724 on a PixHawk with FRAM);
        longer plans are split into legs that each end at a line end (docs/contracts.md).
    turn_radius_m : the boat's turning radius; survey lines are smoothed over at least
        twice this (and over the map's resolution), so their curvature is one it can follow.
    current : the river's current (missions/planner/current.py); None: still water.
    boat_speed_mps, wp_speed_mps : the boat's speed through the water and the autopilot's
        WP_SPEED over the ground (None: not limiting), for the time model (timing.py).
    """

    spacing_m: float
    footprint_m: float | None = None
    margin_m: float = 3.0
    end_behaviour: str = "far_end"
    delta_w_m: float | None = None
    min_cluster_m: float | None = None
    z_rays: int = 7
    z_alpha_deg: float = 5.0
    z_theta0_deg: float = 45.0
    z_delta_eps: float = 0.10
    z_fixed_deg: float = 45.0
    simplify_m: float | None = None
    turn_radius_m: float = 5.0
    capacity: int = 724
    current: str | None = None  # missions/planner/current.py: uniform:V, profile:V[:DEPTH.tif], grid:FILE.tif
    boat_speed_mps: float = 2.0  # through the water, at survey throttle (timing.py)
    wp_speed_mps: float | None = None  # the autopilot's WP_SPEED over ground; None: not limiting

    @property
    def footprint(self) -> float:
        return self.footprint_m if self.footprint_m is not None else self.spacing_m

    @property
    def tolerance_m(self) -> float:
        """Cross-track tolerance: ``simplify_m``, default a tenth of the footprint, at most 1 m."""
        return self.simplify_m if self.simplify_m is not None else min(1.0, self.footprint / 10.0)

    @property
    def inner_tolerance_m(self) -> float:
        """Most an L-Cover inner pass may take: ``simplify_m``, default min(2 m, footprint / 5).

        An outer pass runs at the footprint's edge on the bank, so a cut corner
        leaves a strip of the bank unswept (and the margin keeps its points); an
        inner pass's neighbours sweep what a cut corner leaves where they are
        closer than the footprint (pass counts round up): see lanes.pass_tolerances.
        """
        return self.simplify_m if self.simplify_m is not None else min(2.0, self.footprint / 5.0)

    @property
    def delta_w(self) -> float:
        return self.delta_w_m if self.delta_w_m is not None else min(self.spacing_m, 10.0)

    def check(self, source: str = "parameters") -> None:
        def bad(name: str, value: object, why: str) -> BadInputError:
            return BadInputError(source, name, f"{value!r}: {why}")

        for name in ("spacing_m", "footprint_m", "delta_w_m", "min_cluster_m", "z_alpha_deg", "turn_radius_m"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(v) or v <= 0):
                raise bad(name, v, "must be a positive number")
        for name in ("spacing_m", "footprint_m", "delta_w_m"):
            v = getattr(self, name)
            if v is not None and v < MIN_SPACING_M:
                raise bad(name, v, f"below {MIN_SPACING_M:g} m (no sounder's footprint is that small: "
                          "a plan at that scale covers nothing)")
        if self.z_rays > MAX_RAYS:
            raise bad("z_rays", self.z_rays, f"at most {MAX_RAYS}")
        if self.simplify_m is not None and (not math.isfinite(self.simplify_m) or self.simplify_m < 0):
            raise bad("simplify_m", self.simplify_m, "must be zero or positive")
        if not math.isfinite(self.margin_m) or self.margin_m < 0:
            raise bad("margin_m", self.margin_m, "must be zero or positive")
        if self.end_behaviour not in END_BEHAVIOURS:
            raise bad("end_behaviour", self.end_behaviour, f"expected one of {END_BEHAVIOURS}")
        if not math.isfinite(self.boat_speed_mps) or self.boat_speed_mps <= 0:
            raise bad("boat_speed_mps", self.boat_speed_mps, "the boat's speed through the water must be a "
                      "positive number of m/s")
        if self.wp_speed_mps is not None and (not math.isfinite(self.wp_speed_mps) or self.wp_speed_mps <= 0):
            raise bad("wp_speed_mps", self.wp_speed_mps, "WP_SPEED must be a positive number of m/s")
        if self.capacity < 2:
            raise bad("capacity", self.capacity, "the autopilot must hold home and one item")
        if self.z_rays < 1:
            raise bad("z_rays", self.z_rays, "need at least one ray")
        for name in ("z_theta0_deg", "z_fixed_deg"):
            v = getattr(self, name)
            if not 0 < v < 90:
                raise bad(name, v, "must be between 0 and 90 degrees")
        if not 0 < self.z_theta0_deg + (self.z_rays - 1) * self.z_alpha_deg < 90:
            raise bad("z_alpha_deg", self.z_alpha_deg, "the last ray must stay under 90 degrees")
        if not 0 <= self.z_delta_eps:
            raise bad("z_delta_eps", self.z_delta_eps, "must be zero or positive")


@dataclass
class Run:
    """A polyline with one role; consecutive runs share their end points."""

    pts: FloatArray
    role: str
    line: int | None = None
    #: Cross-track tolerance for this run's waypoints; None: the plan's (PlanParams.tolerance_m).
    tolerance_m: float | None = None
    #: How far its waypoints' legs may leave the line (Router.simplify), as fractions of
    #: the tolerance along the line's left normal: (right, left), e.g. (−1, 1) either side.
    #: None: the waypoints stay on the line (Douglas–Peucker; Z-Cover's legs, T-Cover's lines).
    #: With its own ``tolerance_m`` too: the fewer waypoints of Douglas–Peucker at
    #: ``tolerance_m`` and of straddling within this band of the plan's tolerance.
    straddle: tuple[float, float] | None = None


@dataclass
class Cluster:
    """An L-Cover width cluster: stations [i0, i1] covered by ``passes`` passes."""

    u0_m: float
    u1_m: float
    passes: int
    chord0: tuple[tuple[float, float], tuple[float, float]]


@dataclass
class Proposal:
    runs: list[Run]
    clusters: list[Cluster] = field(default_factory=list)


class PatternStrategy(Protocol):
    """One coverage pattern: proposes runs on a reach frame; the pipeline makes them legal."""

    name: str

    def station_step_m(self, params: PlanParams) -> float: ...

    def propose(self, frame: ReachFrame, params: PlanParams) -> Proposal: ...


class RunBuilder:
    """Collects runs so that each starts where the previous one ended."""

    def __init__(self) -> None:
        self.runs: list[Run] = []
        self.next_line = 0

    @property
    def cur(self) -> FloatArray | None:
        return self.runs[-1].pts[-1] if self.runs else None

    def add(self, pts: FloatArray | list[tuple[float, float]], role: str, connect: str = "turn",
            tolerance_m: float | None = None, straddle: tuple[float, float] | None = None) -> None:
        arr = np.asarray(pts, float).reshape(-1, 2)
        if len(arr) == 0:
            return
        cur = self.cur
        if cur is not None and not np.allclose(cur, arr[0]):
            self.runs.append(Run(np.vstack([cur, arr[0]]), connect, None))
        if len(arr) >= 2:
            line = None
            if role == "survey":
                line = self.next_line
                self.next_line += 1
            self.runs.append(Run(arr, role, line, tolerance_m, straddle))
        elif cur is None:
            self.runs.append(Run(arr, "transit", None))


def smooth_line(pts: FloatArray, sigma_m: float) -> FloatArray:
    """Gaussian smoothing along a polyline of roughly even vertex spacing; ends stay put.

    A line copied from cross-sections inherits every step of the bank (a pixel
    staircase on grid maps, chord noise on bends); ArduPilot steers to each
    waypoint, so those steps become weaving. Smoothing over ``sigma_m`` keeps the
    river's bends (much longer) and removes the steps (much shorter).
    """
    n = len(pts)
    if n < 3 or sigma_m <= 0:
        return pts
    step = float(np.hypot(*np.diff(pts, axis=0).T).mean())
    k = sigma_m / max(step, 1e-9)
    half = int(math.ceil(3 * k))
    if half < 1:
        return pts
    x = np.arange(-half, half + 1)
    w = np.exp(-0.5 * (x / k) ** 2)
    w /= w.sum()
    # Odd reflection about the end points keeps the ends fixed and the end tangent straight.
    h = min(half, n - 1)
    pad0 = 2 * pts[0] - pts[1 : h + 1][::-1]
    pad1 = 2 * pts[-1] - pts[-h - 1 : -1][::-1]
    ext = np.vstack([np.repeat(pad0[:1], half - h, axis=0), pad0, pts, pad1, np.repeat(pad1[-1:], half - h, axis=0)])
    out = np.column_stack([np.convolve(ext[:, 0], w, mode="valid"), np.convolve(ext[:, 1], w, mode="valid")])
    out[0], out[-1] = pts[0], pts[-1]
    return out


def smooth_across(stations: list[Station], pts: FloatArray, sigma_m: float) -> FloatArray:
    """Smooth a line through one point per station in its lateral coordinate t only.

    The centreline is already smooth, so smoothing t along it removes the steps
    the bank put into the line (pixel staircase, chord noise) without cutting the
    river's bends. Each t stays inside the free interval of its station that held
    the original point, so the line stays in the free water.
    """
    if len(pts) < 3 or sigma_m <= 0:
        return pts
    frame = np.asarray([(*st.centre, *st.normal, st.u_m) for st in stations], float)
    c, nrm, u = (np.ascontiguousarray(frame[:, k]) for k in (slice(0, 2), slice(2, 4), 4))
    t = np.einsum("ij,ij->i", pts - c, nrm)
    ts = smooth_line(np.column_stack([u, t]), sigma_m)[:, 1]
    single = np.asarray([len(st.intervals) == 1 for st in stations])
    if single.any():  # one free interval: clamp to it, if it held the original point
        iv = np.asarray([stations[k].intervals[0] for k in np.nonzero(single)[0]], float)
        a, b, tk = iv[:, 0], iv[:, 1], t[single]
        held = (a - 1e-6 <= tk) & (tk <= b + 1e-6)
        ts[single] = np.where(held, np.minimum(np.maximum(ts[single], a), b), tk)
    for k in np.nonzero(~single)[0]:
        for a0, b0 in stations[k].intervals:
            if a0 - 1e-6 <= t[k] <= b0 + 1e-6:
                ts[k] = min(max(ts[k], a0), b0)
                break
        else:
            ts[k] = t[k]
    return np.asarray(c + ts[:, None] * nrm, float)


#: On a grid map, survey lines are smoothed over this many pixels (see line_sigma_m).
GRID_SIGMA_PX = 3.0


def line_sigma_m(frame: ReachFrame, params: PlanParams) -> float:
    """How far survey lines are smoothed: half the turning radius, or GRID_SIGMA_PX pixels on a grid.

    More smoothing pulls the outer passes off the bank's bulges (measured on the
    Roanoke polygon: σ = 10 m costs 0.7 % of coverage, 5 m 0.2 %); less leaves a
    grid's staircase in.
    """
    return max(0.5 * params.turn_radius_m, GRID_SIGMA_PX * (frame.resolution_m or 0.0))


def middle_points(stations: list[Station]) -> FloatArray:
    return np.asarray([st.at_free_coordinate(st.free_length_m / 2.0) for st in stations], float)
