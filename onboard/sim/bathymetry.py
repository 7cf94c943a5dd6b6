"""Synthetic, seeded river bathymetry over a water polygon.

``Bathymetry.from_map(path, seed).depth(x, y)`` is a pure function of local metric
coordinates (``missions.river.geo.LocalProjection.around`` the map's water polygon),
vectorised over numpy arrays, NaN outside the water. The simulator's sounder reads
it; the post-survey tool and the tests compare measured depth maps against it.

The model, with ``c`` the centrality (0 at a bank or island shore, 1 mid-channel,
from the exact distance to the shore over the local half-width):

- **thalweg and shoaling banks**: ``h = h_bank + (h_thalweg - h_bank) * (1 - (1 - c)**2)``;
  ``h_thalweg`` scales with the reach's median width (4 % of it, clamped to 2-8 m),
  ``h_bank`` = 0.3 m;
- **pools and riffles**: ``h *= 1 + 0.15 * sin(2 pi s / L + phi)`` along the river
  (``s`` = distance from the upstream end, ``L`` 300-600 m and ``phi`` from the seed);
- **a scour hole**: a Gaussian pit 3 m deeper, sigma max(8 m, 0.3 half-width), mid-channel;
- **a bar**: a Gaussian shoal removing 85 % of the depth, sigma max(15 m, 0.7
  half-width), off-centre (c about 0.5); depth never below 0.2 m in the water.

Feature positions and phases come from ``numpy.random.default_rng(seed)`` only, so
the same map and seed give the same river bed on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard.sim.river import River

FloatArray = npt.NDArray[np.float64]

MIN_DEPTH_M = 0.2
BANK_DEPTH_M = 0.3


@dataclass(frozen=True)
class Feature:
    """A Gaussian feature of the bed: ``amplitude_m`` > 0 deepens, < 0 shoals (relative)."""

    kind: str
    x: float
    y: float
    sigma_m: float
    amplitude: float


class Bathymetry:
    """Depth below the water surface (m, positive down) over a river's water area."""

    def __init__(self, river: River, seed: int = 0) -> None:
        self.river = river
        self.seed = seed
        f = river.field
        rng = np.random.default_rng(seed)
        wet_half = f.half_width_m[f.wet]
        median_width = 2.0 * float(np.median(wet_half)) if wet_half.size else 20.0
        self.thalweg_depth_m = float(min(8.0, max(2.0, 0.04 * median_width)))
        self.pool_length_m = float(rng.uniform(300.0, 600.0))
        self.pool_phase = float(rng.uniform(0.0, 2 * math.pi))
        cen = np.where(f.wet, f.dist_bank_m / f.half_width_m, 0.0)
        ii, jj = np.nonzero(f.wet)
        mid = np.nonzero(cen[ii, jj] > 0.8)[0]
        off = np.nonzero((cen[ii, jj] > 0.4) & (cen[ii, jj] < 0.6))[0]
        if mid.size == 0:
            mid = np.arange(ii.size)
        if off.size == 0:
            off = np.arange(ii.size)
        # Keep the features away from the cut ends, where a survey may not reach.
        along = f.along_m[ii, jj]
        lo, hi = np.percentile(along, [15, 85]) if along.size else (0.0, 0.0)
        mid_in = mid[(along[mid] >= lo) & (along[mid] <= hi)]
        off_in = off[(along[off] >= lo) & (along[off] <= hi)]
        mid = mid_in if mid_in.size else mid
        off = off_in if off_in.size else off
        feats: list[Feature] = []
        k = int(rng.choice(mid))
        hw = float(f.half_width_m[ii[k], jj[k]])
        feats.append(Feature("scour_hole", float(f.x0 + jj[k] * f.cell_m), float(f.y0 + ii[k] * f.cell_m),
                             max(8.0, 0.3 * hw), 3.0))
        k = int(rng.choice(off))
        hw = float(f.half_width_m[ii[k], jj[k]])
        feats.append(Feature("bar", float(f.x0 + jj[k] * f.cell_m), float(f.y0 + ii[k] * f.cell_m),
                             max(15.0, 0.7 * hw), -0.85))
        self.features: tuple[Feature, ...] = tuple(feats)

    @classmethod
    def from_map(cls, path: str | Path, seed: int = 0) -> Bathymetry:
        """The bathymetry the simulator uses for this map file and seed."""
        return cls(River.load(path), seed)

    def depth(self, x: Any, y: Any) -> FloatArray:
        """Depth (m) at local (x, y) metres; arrays broadcast; NaN outside the water."""
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        f = self.river.field
        c = f.centrality(xa, ya)
        h = BANK_DEPTH_M + (self.thalweg_depth_m - BANK_DEPTH_M) * (1.0 - (1.0 - c) ** 2)
        s = f.sample(f.along_m, xa, ya)
        h = h * (1.0 + 0.15 * np.sin(2 * math.pi * np.nan_to_num(s) / self.pool_length_m + self.pool_phase))
        for ft in self.features:
            g = np.exp(-((xa - ft.x) ** 2 + (ya - ft.y) ** 2) / (2 * ft.sigma_m**2))
            if ft.amplitude > 0:
                h = h + ft.amplitude * g
            else:
                h = h * (1.0 + ft.amplitude * g)
        return np.where(np.isfinite(c), np.maximum(h, MIN_DEPTH_M), np.nan)

    def depth_lonlat(self, lon: Any, lat: Any) -> FloatArray:
        """Depth (m) at WGS84 positions."""
        x, y = self.river.proj.to_local(lon, lat)
        return self.depth(x, y)

    def describe(self) -> dict[str, Any]:
        """Parameters and feature positions (for docs, logs and the start-up line)."""
        out: dict[str, Any] = {"seed": self.seed, "thalweg_depth_m": round(self.thalweg_depth_m, 2),
                               "pool_length_m": round(self.pool_length_m, 1)}
        for ft in self.features:
            lon, lat = self.river.proj.to_wgs84(ft.x, ft.y)
            out[ft.kind] = {"lon": round(float(lon), 7), "lat": round(float(lat), 7),
                            "sigma_m": round(ft.sigma_m, 1)}
        return out


# --------------------------------------------------------------------------- hydrography
# The truths of issue 21: a water level on a datum that rises in time and slopes along
# the river, a transducer at a lever arm from the GNSS antenna, the water's sound speed.
# Bed elevations on the datum are fixed: ``z_bed = level(chainage, t=0) - depth(x, y)``;
# the depth below the surface at time t is ``depth(x, y) + stage rise(t)``.


@dataclass(frozen=True)
class HydroSettings:
    """What the simulator's hydrographic truths are made of (docs/simulator.md).

    The defaults are the simulator as it was before them: the transducer ``draft_m``
    straight below an antenna at the waterline, a still level, no attitude, the sounder
    using the water's true sound speed, no ellipsoid heights.
    """

    #: GNSS antenna phase centre -> transducer face, boat frame (forward, starboard, down) m;
    #: None: (0, 0, draft), straight below an antenna at the waterline.
    lever_arm_m: tuple[float, float, float] | None = None
    draft_m: float = 0.2  # transducer face below the waterline, boat level
    #: The water level on the datum at chainage 0 (the reach's upstream end) at t = 0, m.
    level0_m: float = 100.0
    stage_rise_m: float = 0.0  # the level rises this much ...
    stage_rise_s: float = 3600.0  # ... linearly over these simulated seconds ...
    stage_rise_start_s: float = 0.0  # ... from this simulated time on
    slope_m_per_km: float = 0.0  # the level falls this much per km of chainage downstream
    water_temperature_c: float = 12.5
    #: The sound speed the sounder assumes; None: it knows the water's (no sound-speed error).
    sounder_sound_speed_mps: float | None = None
    #: Ellipsoid height minus datum height (a geoid separation), m.
    geoid_separation_m: float = 0.0
    #: GPS_RAW_INT reports ellipsoid heights (alt, alt_ellipsoid) and h_acc/v_acc.
    gnss_heights: bool = False
    gnss_fix_type: int = 3  # 3 3D, 5 RTK float, 6 RTK fixed
    gnss_v_sigma_m: float = 0.03  # vertical error (1 sigma), a Gauss-Markov process
    gnss_v_tau_s: float = 30.0
    roll_amplitude_deg: float = 0.0  # roll = A sin(2 pi t / T): waves abeam
    roll_period_s: float = 4.0
    pitch_amplitude_deg: float = 0.0
    pitch_period_s: float = 2.7
    pitch_trim_deg: float = 0.0  # a constant bow-up trim

    def __post_init__(self) -> None:
        problems = []
        arm = self.lever_arm
        if not all(math.isfinite(v) and abs(v) <= 10.0 for v in arm):
            problems.append(f"lever arm {arm}: expected three numbers within ±10 m")
        elif self.antenna_height_m < 0:
            problems.append(f"lever arm down {arm[2]} m is less than the draft {self.draft_m} m: "
                            "the antenna would be under water")
        if not 0 <= self.draft_m <= 10:
            problems.append(f"draft {self.draft_m} m: expected 0..10")
        if not 0 <= self.water_temperature_c <= 40:
            problems.append(f"water temperature {self.water_temperature_c} °C: expected 0..40")
        c = self.sounder_sound_speed_mps
        if c is not None and not 1300 <= c <= 1700:
            problems.append(f"sounder sound speed {c} m/s: expected 1300..1700")
        if not self.stage_rise_s > 0:
            problems.append(f"stage rise time {self.stage_rise_s} s: expected > 0")
        if self.gnss_fix_type not in (3, 4, 5, 6):
            problems.append(f"GNSS fix type {self.gnss_fix_type}: expected 3, 4, 5 or 6")
        for name in ("level0_m", "stage_rise_m", "slope_m_per_km", "geoid_separation_m",
                     "roll_amplitude_deg", "pitch_amplitude_deg", "pitch_trim_deg"):
            if not math.isfinite(getattr(self, name)):
                problems.append(f"{name} {getattr(self, name)}: expected a finite number")
        for name in ("roll_period_s", "pitch_period_s", "gnss_v_tau_s"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} {getattr(self, name)}: expected > 0")
        if not 0 <= self.gnss_v_sigma_m <= 10:
            problems.append(f"gnss_v_sigma_m {self.gnss_v_sigma_m}: expected 0..10")
        if problems:
            from onboard.sim.errors import SimConfigError

            raise SimConfigError("hydrography: " + "; ".join(problems))

    @property
    def lever_arm(self) -> tuple[float, float, float]:
        return self.lever_arm_m if self.lever_arm_m is not None else (0.0, 0.0, self.draft_m)

    @property
    def antenna_height_m(self) -> float:
        """The antenna above the waterline, boat level: lever arm down minus draft."""
        return self.lever_arm[2] - self.draft_m

    @property
    def true_sound_speed_mps(self) -> float:
        from missions.survey.soundspeed import fresh_water_sound_speed

        return float(fresh_water_sound_speed(self.water_temperature_c))

    @property
    def range_factor(self) -> float:
        """reported range / true range (assumed speed over true speed; 1 without one)."""
        c = self.sounder_sound_speed_mps
        return 1.0 if c is None else c / self.true_sound_speed_mps

    def stage_rise(self, t: Any) -> Any:
        """The level's rise since t = 0 at simulated time ``t`` (s), m."""
        frac = np.clip((np.asarray(t, float) - self.stage_rise_start_s) / self.stage_rise_s, 0.0, 1.0)
        return self.stage_rise_m * frac

    def attitude(self, t: float) -> tuple[float, float]:
        """(roll, pitch) in radians at simulated time ``t``: small oscillations."""
        roll = self.roll_amplitude_deg * math.sin(2 * math.pi * t / self.roll_period_s)
        pitch = self.pitch_trim_deg + self.pitch_amplitude_deg * math.sin(
            2 * math.pi * t / self.pitch_period_s + 1.0)
        return math.radians(roll), math.radians(pitch)

    def describe(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["lever_arm_m"] = list(self.lever_arm)
        d["antenna_height_above_waterline_m"] = round(self.antenna_height_m, 6)
        d["true_sound_speed_mps"] = round(self.true_sound_speed_mps, 4)
        return d


#: Issue 21's acceptance scenario (``riverine sim --scenario hydro21``).
SCENARIOS: dict[str, dict[str, Any]] = {
    "hydro21": {
        "lever_arm_m": (1.0, 0.4, 0.3), "water_temperature_c": 8.0,
        "sounder_sound_speed_mps": 1500.0, "stage_rise_m": 0.4, "stage_rise_s": 1200.0,
        "slope_m_per_km": 0.2, "geoid_separation_m": 47.6, "gnss_heights": True,
        "gnss_fix_type": 6, "gnss_v_sigma_m": 0.03, "roll_amplitude_deg": 2.0,
        "pitch_amplitude_deg": 1.0, "pitch_trim_deg": 0.5,
    },
}
#: What the scenario sets outside the hydrography: RTK-like horizontal error (m).
SCENARIO_GPS_NOISE_M = {"hydro21": 0.02}


def body_to_ned(roll: float, pitch: float, heading: float, v: tuple[float, float, float]
                ) -> tuple[float, float, float]:
    """A body-frame vector (forward, starboard, down) in north, east, down (ZYX Euler:
    heading clockwise from north, pitch bow up, roll starboard down; radians)."""
    f, s, d = v
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    ch, sh = math.cos(heading), math.sin(heading)
    n = cp * ch * f + (sr * sp * ch - cr * sh) * s + (cr * sp * ch + sr * sh) * d
    e = cp * sh * f + (sr * sp * sh + cr * ch) * s + (cr * sp * sh - sr * ch) * d
    down = -sp * f + sr * cp * s + cr * cp * d
    return n, e, down


class Hydro:
    """The truths: bed elevation on the datum, the water level, where the transducer is.

    Pure functions of the map, the seed and :class:`HydroSettings`:
    ``Hydro(Bathymetry.from_map(MAP, seed), settings)`` in a test is the simulator's.
    """

    def __init__(self, bathy: Bathymetry, settings: HydroSettings | None = None) -> None:
        self.bathy = bathy
        self.settings = settings or HydroSettings()

    def chainage(self, x: Any, y: Any) -> FloatArray:
        """Distance along the river from its upstream end, m: the simulator's flow field
        (the shortest path through the water from the launch end), interpolated over the
        wet cells only, so it is smooth up to the banks; NaN off the grid."""
        f = self.bathy.river.field
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        return f.sample(f.along_m, xa, ya, only=f.wet)

    def level_at_chainage(self, s: Any, t: Any) -> FloatArray:
        st = self.settings
        return np.asarray(st.level0_m - st.slope_m_per_km * np.asarray(s, float) / 1000.0
                          + st.stage_rise(t), float)

    def water_level(self, x: Any, y: Any, t: Any) -> FloatArray:
        """The water surface's height on the datum at local (x, y) at simulated time t, m."""
        return self.level_at_chainage(self.chainage(x, y), t)

    def bed_elevation(self, x: Any, y: Any) -> FloatArray:
        """The river bed's elevation on the datum at local (x, y), m (NaN outside the water)."""
        return self.level_at_chainage(self.chainage(x, y), 0.0) - self.bathy.depth(x, y)

    def bed_elevation_lonlat(self, lon: Any, lat: Any) -> FloatArray:
        x, y = self.bathy.river.proj.to_local(lon, lat)
        return self.bed_elevation(x, y)

    def depth(self, x: Any, y: Any, t: Any) -> FloatArray:
        """Depth below the water surface at time t, m."""
        return np.asarray(self.bathy.depth(x, y) + self.settings.stage_rise(t), float)

    def transducer(self, t: float, x: float, y: float, heading: float) -> dict[str, float]:
        """Where the transducer is, the antenna at local (x, y) with ``heading`` (rad) at t."""
        roll, pitch = self.settings.attitude(t)
        n, e, down = body_to_ned(roll, pitch, heading, self.settings.lever_arm)
        return {"x": x + e, "y": y + n, "below_waterline": down - self.settings.antenna_height_m,
                "roll": roll, "pitch": pitch}

    def antenna_ellipsoid_height(self, t: float, x: float, y: float) -> float:
        """The antenna's true height above the ellipsoid (level + antenna height + separation)."""
        st = self.settings
        return float(self.water_level(x, y, t)) + st.antenna_height_m + st.geoid_separation_m

    def gauges(self, fractions: tuple[float, ...] = (0.1, 0.9)) -> list[dict[str, Any]]:
        """Two gauges mid-channel, at 10 % and 90 % of the reach's chainage."""
        f = self.bathy.river.field
        wet = f.wet & (f.dist_bank_m > 0)
        ii, jj = np.nonzero(wet)
        along = f.along_m[ii, jj]
        cen = f.dist_bank_m[ii, jj] / np.maximum(f.half_width_m[ii, jj], 1e-9)
        out = []
        top = float(along.max()) if along.size else 0.0
        for k, frac in enumerate(fractions):
            target = frac * top
            near = np.abs(along - target) <= max(2 * f.cell_m, 0.01 * top)
            idx = np.nonzero(near)[0] if near.any() else np.array([int(np.argmin(np.abs(along - target)))])
            best = idx[int(np.argmax(cen[idx]))]
            x, y = float(f.x0 + jj[best] * f.cell_m), float(f.y0 + ii[best] * f.cell_m)
            lon, lat = self.bathy.river.proj.to_wgs84(x, y)
            name = "upstream" if k == 0 else "downstream" if k == len(fractions) - 1 else f"gauge{k}"
            out.append({"name": name, "x": x, "y": y, "lon": float(lon), "lat": float(lat),
                        "chainage_m": float(self.chainage(x, y))})
        return out
