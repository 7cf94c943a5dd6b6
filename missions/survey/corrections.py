"""Corrections per sounding: from a sounder's raw range at the antenna's position to the
bed's elevation on a vertical datum at the transducer (docs/survey.md, "Corrections").

Pure and vectorised (numpy only): every function takes arrays, one element per
sounding, and returns arrays; nothing here reads a file. ``apply_corrections`` runs
the chain and keeps every input beside every output (:class:`Corrected`), so a
report can state what was applied to each sounding.

Frames and signs:

- Body frame: x forward, y starboard, z down (the lever arm ``(f, s, d)`` from the
  GNSS antenna's phase centre to the transducer face).
- Attitude: roll positive starboard down, pitch positive bow up, heading clockwise
  from true north (MAVLink ATTITUDE; the aerospace z-y-x Euler convention).
- Local level frame: north, east, down (NED). A body vector ``b`` is
  ``R_z(heading) R_y(pitch) R_x(roll) b`` in NED.
- Map frame: UTM easting/northing. Grid north differs from true north by the
  meridian convergence ``gamma`` (grid north is ``gamma`` east of true north at a
  point east of the central meridian, northern hemisphere), so a true-north
  vector is turned by ``-gamma`` onto the grid.
- Heights up positive; depths down positive. ``bed_elevation_m`` is on the
  vertical datum; ``depth_below_datum_m = -bed_elevation_m`` (a sounding datum's
  convention: positive down from the datum's zero).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from missions.survey.errors import SurveyInputError
from missions.survey.soundspeed import fresh_water_sound_speed

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: A lever arm longer than this in any axis is refused: a small survey boat's antenna is
#: within a few metres of its transducer; 50 m is a typo (cm for m, or a sign).
MAX_LEVER_ARM_M = 10.0
#: Attitude is interpolated between samples at most this far apart (s); a sounding in a
#: longer gap, or outside the attitude record, is flagged ``no_attitude``.
MAX_ATTITUDE_GAP_S = 1.0


@dataclass(frozen=True, slots=True)
class SurveySetup:
    """The boat's geometry and sounder settings (the log's ``riverine.survey_setup``)."""

    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    antenna_height_above_waterline_m: float | None = None
    transducer_draft_m: float | None = None
    sounder_sound_speed_mps: float = 1500.0
    sound_speed_mps: float | None = None
    sounder_latency_s: float = 0.0
    source: str = "defaults"

    def check(self) -> None:
        """Refuse what cannot be a boat: ``SurveyInputError`` naming the key and value."""
        for axis, v in zip(("forward", "starboard", "down"), self.lever_arm_m, strict=True):
            if not np.isfinite(v) or abs(v) > MAX_LEVER_ARM_M:
                raise SurveyInputError(
                    f"{self.source}: antenna_to_transducer_m {list(self.lever_arm_m)}: the {axis} "
                    f"offset {v} m is over {MAX_LEVER_ARM_M:g} m (metres, antenna to transducer)"
                )
        if not 1300.0 <= self.sounder_sound_speed_mps <= 1700.0:
            raise SurveyInputError(
                f"{self.source}: sounder_sound_speed_mps {self.sounder_sound_speed_mps}: expected 1300-1700 m/s"
            )
        if self.sound_speed_mps is not None and not 1300.0 <= self.sound_speed_mps <= 1700.0:
            raise SurveyInputError(
                f"{self.source}: sound_speed_mps {self.sound_speed_mps}: expected 1300-1700 m/s"
            )
        d = self.transducer_draft_m
        if d is not None and not (np.isfinite(d) and -1.0 <= d <= 10.0):
            raise SurveyInputError(f"{self.source}: transducer_draft_m {d}: expected 0..10 m")
        h = self.antenna_height_above_waterline_m
        if h is not None and not (np.isfinite(h) and -1.0 <= h <= MAX_LEVER_ARM_M):
            raise SurveyInputError(
                f"{self.source}: antenna_height_above_waterline_m {h}: expected 0..{MAX_LEVER_ARM_M:g} m"
            )


# --------------------------------------------------------------------------- attitude


def interp_angles(
    t_src: npt.NDArray[np.int64], deg: FloatArray, t: npt.NDArray[np.int64], *, wrap: bool
) -> FloatArray:
    """Linear interpolation of an angle series at times ``t`` (ns).

    With ``wrap`` (heading) the series is unwrapped first, so 359° → 1° passes through
    0°, not 180°. Outside the series the end values are held (flagged by the caller).
    """
    rad = np.radians(np.asarray(deg, float))
    if wrap:
        rad = np.unwrap(rad)
    ts = (np.asarray(t_src, np.int64) - t_src[0]).astype(float)
    tt = (np.asarray(t, np.int64) - t_src[0]).astype(float)
    out: FloatArray = np.degrees(np.interp(tt, ts, rad))
    if wrap:
        out = np.mod(out, 360.0)
    return out


def attitude_at(
    t_att_ns: npt.NDArray[np.int64],
    roll_deg: FloatArray,
    pitch_deg: FloatArray,
    heading_deg: FloatArray,
    t_ns: npt.NDArray[np.int64],
    *,
    max_gap_s: float = MAX_ATTITUDE_GAP_S,
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """Roll, pitch, heading at each sounding's time, and whether it was bracketed.

    ``ok`` is False where the sounding lies outside the attitude record or in a gap
    longer than ``max_gap_s`` between two samples.
    """
    n = len(t_ns)
    if len(t_att_ns) < 2:
        z = np.zeros(n)
        return z, z.copy(), z.copy(), np.zeros(n, bool)
    order = np.argsort(t_att_ns, kind="stable")
    ta = np.asarray(t_att_ns, np.int64)[order]
    r = interp_angles(ta, np.asarray(roll_deg, float)[order], t_ns, wrap=False)
    p = interp_angles(ta, np.asarray(pitch_deg, float)[order], t_ns, wrap=False)
    h = interp_angles(ta, np.asarray(heading_deg, float)[order], t_ns, wrap=True)
    i = np.clip(np.searchsorted(ta, t_ns), 1, len(ta) - 1)
    gap = (ta[i] - ta[i - 1]) > max_gap_s * 1e9
    inside = (t_ns >= ta[0]) & (t_ns <= ta[-1])
    return r, p, h, inside & ~gap


def rotate_body_to_ned(
    body: tuple[float, float, float], roll_deg: FloatArray, pitch_deg: FloatArray, heading_deg: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A body-frame vector ``(forward, starboard, down)`` in north, east, down.

    ``R = R_z(heading) · R_y(pitch) · R_x(roll)`` (z-y-x Euler angles).
    """
    f, s, d = (float(v) for v in body)
    phi, th, psi = (np.radians(np.asarray(a, float)) for a in (roll_deg, pitch_deg, heading_deg))
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    # R_x(roll) then R_y(pitch): the vector in a level frame aligned with the heading.
    y1 = cf * s - sf * d
    z1 = sf * s + cf * d
    x2 = ct * f + st * z1
    z2 = -st * f + ct * z1
    north = cp * x2 - sp * y1
    east = sp * x2 + cp * y1
    return north, east, z2


def transducer_xy(
    x_ant: FloatArray, y_ant: FloatArray, north_m: FloatArray, east_m: FloatArray, convergence_deg: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The transducer on the map grid: the antenna plus the lever arm's level offset.

    ``convergence_deg``: the meridian convergence at the point (grid north's bearing
    from true north, positive east). A true (north, east) offset is turned by it.
    """
    g = np.radians(np.asarray(convergence_deg, float))
    cg, sg = np.cos(g), np.sin(g)
    dx = east_m * cg - north_m * sg  # grid easting
    dy = north_m * cg + east_m * sg  # grid northing
    return x_ant + dx, y_ant + dy


# ------------------------------------------------------------------------ sound speed


def true_range(raw_m: FloatArray, assumed_mps: float, true_mps: FloatArray) -> FloatArray:
    """The range at the true sound speed: the travel time is what was measured."""
    out: FloatArray = np.asarray(raw_m, float) * np.asarray(true_mps, float) / float(assumed_mps)
    return out


def sound_speed_from_temperature(temperature_c: FloatArray) -> FloatArray:
    """Fresh-water sound speed per sounding (Marczak 1997; ``soundspeed``)."""
    try:
        return fresh_water_sound_speed(np.asarray(temperature_c, float))
    except ValueError as err:
        raise SurveyInputError(f"water temperature: {err}") from err


# ----------------------------------------------------------------------- draft, squat


def settlement(speed_mps: FloatArray, table: tuple[tuple[float, float], ...] | None) -> FloatArray:
    """Settlement and squat (m, down positive) by speed through the water.

    ``table``: (speed m/s, settlement m) pairs measured for the boat (the "dynamic draft
    table" of HYPACK/CARIS), interpolated linearly and held beyond its ends; ``None``:
    no settlement.
    """
    v = np.asarray(speed_mps, float)
    if not table:
        return np.zeros_like(v)
    tab = np.asarray(sorted(table), float)
    out: FloatArray = np.interp(v, tab[:, 0], tab[:, 1])
    return out


# --------------------------------------------------------------------------- the chain


VerticalMode = Literal["water_level", "gnss", "none"]


@dataclass(frozen=True, slots=True)
class CorrectionSwitches:
    """Which corrections are applied (all by default): switching one off shows what it does."""

    lever_arm: bool = True
    sound_speed: bool = True
    draft: bool = True
    vertical: bool = True


@dataclass(frozen=True, slots=True)
class CorrectionInputs:
    """What the chain needs per sounding (n each), the boat's setup and the vertical reference.

    ``water_level_m``: the water surface on the datum at each sounding (mode
    ``water_level``: from gauges, ``gauges.level_at``). ``antenna_ellipsoid_h_m`` and
    ``separation_m`` (datum height = ellipsoid height - separation) for mode ``gnss``.
    """

    t_ns: npt.NDArray[np.int64]
    x_antenna: FloatArray
    y_antenna: FloatArray
    raw_range_m: FloatArray
    speed_mps: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    heading_deg: FloatArray
    convergence_deg: FloatArray
    sound_speed_mps: FloatArray
    setup: SurveySetup
    vertical: VerticalMode
    water_level_m: FloatArray | None = None
    antenna_ellipsoid_h_m: FloatArray | None = None
    separation_m: FloatArray | None = None
    settlement_table: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True, slots=True)
class Corrected:
    """Every sounding's inputs and results (n each), and the switches it was made with."""

    inputs: CorrectionInputs
    switches: CorrectionSwitches
    x: FloatArray  # transducer, map grid
    y: FloatArray
    lever_north_m: FloatArray
    lever_east_m: FloatArray
    lever_down_m: FloatArray  # the lever arm's vertical component at the sounding's attitude
    range_m: FloatArray  # below the transducer at the true sound speed
    transducer_depth_m: FloatArray  # below the water surface: draft + settlement
    settlement_m: FloatArray
    water_surface_m: FloatArray  # on the datum (nan in mode "none")
    depth_below_surface_m: FloatArray
    bed_elevation_m: FloatArray  # on the datum (nan in mode "none")
    extra: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def depth_below_datum_m(self) -> FloatArray:
        out: FloatArray = -self.bed_elevation_m
        return out

    @property
    def n(self) -> int:
        return len(self.x)


def apply_corrections(inp: CorrectionInputs, switches: CorrectionSwitches | None = None) -> Corrected:
    """Lever arm, sound speed, draft and settlement, vertical reference (docs/survey.md).

    Horizontal: transducer = antenna + R(roll, pitch, heading)·(f, s, d), level part,
    onto the grid. Vertical, depth below the surface ``D = draft + settlement + r``
    with ``r = raw · c_true / c_assumed``; then

    - ``water_level``: bed = WL(t, chainage) - D;
    - ``gnss``: bed = (h_antenna - separation) - d_z - r, where ``d_z`` is the lever
      arm's down component at the sounding's attitude (the antenna height carries
      heave, squat and settlement, so neither draft nor settlement enters); the water
      surface is reported as (h_antenna - separation) - H_waterline - (d_z - d).
    """
    sw = switches or CorrectionSwitches()
    s = inp.setup
    n = len(inp.t_ns)
    if sw.lever_arm:
        ln, le, ld = rotate_body_to_ned(s.lever_arm_m, inp.roll_deg, inp.pitch_deg, inp.heading_deg)
    else:
        ln, le, ld = np.zeros(n), np.zeros(n), np.full(n, float(s.lever_arm_m[2]))
    x, y = transducer_xy(inp.x_antenna, inp.y_antenna, ln, le, inp.convergence_deg)
    c = inp.sound_speed_mps if sw.sound_speed else np.full(n, s.sounder_sound_speed_mps)
    r = true_range(inp.raw_range_m, s.sounder_sound_speed_mps, c)
    sett = settlement(inp.speed_mps, inp.settlement_table) if sw.draft else np.zeros(n)
    draft = float(s.transducer_draft_m or 0.0) if sw.draft else 0.0
    tdepth = draft + sett
    if inp.vertical == "water_level":
        if inp.water_level_m is None:
            raise SurveyInputError("vertical reference water_level: no water levels given (--gauge)")
        wl = np.asarray(inp.water_level_m, float)
        if not sw.vertical:
            wl = np.full(n, float(wl[0]) if n else np.nan)  # one level for the whole run
        d_surf = tdepth + r
        bed = wl - d_surf
        surf = wl
    elif inp.vertical == "gnss":
        if inp.antenna_ellipsoid_h_m is None or inp.separation_m is None:
            raise SurveyInputError("vertical reference gnss: no antenna ellipsoid heights or separation")
        h_datum = np.asarray(inp.antenna_ellipsoid_h_m, float) - np.asarray(inp.separation_m, float)
        if not sw.vertical:
            h_datum = np.full(n, float(np.nanmedian(h_datum)) if n else np.nan)
        bed = h_datum - ld - r
        hw = s.antenna_height_above_waterline_m
        if hw is None:
            hw = float(s.lever_arm_m[2]) - float(s.transducer_draft_m or 0.0)
        surf = h_datum - hw - (ld - float(s.lever_arm_m[2]))
        d_surf = surf - bed
    else:
        d_surf = tdepth + r
        bed = np.full(n, np.nan)
        surf = np.full(n, np.nan)
    return Corrected(
        inputs=inp, switches=sw, x=x, y=y, lever_north_m=ln, lever_east_m=le, lever_down_m=ld,
        range_m=r, transducer_depth_m=tdepth, settlement_m=sett, water_surface_m=surf,
        depth_below_surface_m=d_surf, bed_elevation_m=bed,
    )


def meridian_convergence_deg(epsg: int, lon: FloatArray, lat: FloatArray) -> FloatArray:
    """Grid north's bearing from true north at each point of a projected CRS (pyproj)."""
    from pyproj import Proj

    f = Proj(f"EPSG:{epsg}").get_factors(np.asarray(lon, float), np.asarray(lat, float))
    # pyproj's meridian_convergence: the angle from true north to grid north, degrees
    # (positive when grid north is east of true north).
    return np.asarray(f.meridian_convergence, float)


#: Speed over ground is measured between the soundings this far either side (s).
SPEED_WINDOW_S = 3.0


def speed_over_ground(t_ns: npt.NDArray[np.int64], x: FloatArray, y: FloatArray,
                      window_s: float = SPEED_WINDOW_S) -> FloatArray:
    """Speed (m/s) at each point: the straight distance between the first and the last
    sounding within ``window_s`` either side, over their time apart (for settlement and
    latency). Not a central difference between neighbours: soundings' receipt times
    come in bursts (a serial read returns several sentences; on the simulator at a
    speed-up, several per second of its clock at nearly one wall time), and a distance
    over a few milliseconds is no speed. Under 0.5 s of data in the window: 0."""
    n = len(t_ns)
    if n < 2:
        return np.zeros(n)
    t = (np.asarray(t_ns, np.int64) - t_ns[0]).astype(float) * 1e-9
    lo = np.searchsorted(t, t - window_s, side="left")
    hi = np.searchsorted(t, t + window_s, side="right") - 1
    lo = np.clip(lo, 0, n - 1)
    hi = np.clip(hi, 0, n - 1)
    dt = t[hi] - t[lo]
    dist = np.hypot(x[hi] - x[lo], y[hi] - y[lo])
    out: FloatArray = np.where(dt >= 0.5, dist / np.where(dt > 0, dt, 1.0), 0.0)
    return out
