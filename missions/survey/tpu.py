"""Total propagated uncertainty (TPU) per sounding and per node, at 95 % (docs/survey.md).

Each component is a standard deviation (1σ, metres) per sounding; independent
components add in quadrature. 95 %: vertical ``1.96 σ_v`` (one dimension);
horizontal ``2.448 σ_h`` (a circular 2-D normal with σ_h per axis: √χ²₂(0.95)), as
in IHO S-44 6th ed. §2 and the NOAA/Kluster and CARIS TPU models (Hare, Godin &
Mayer 1995, "Accuracy estimation of Canadian swath and sweep sounding systems",
single-beam terms only: no beam angle or refraction).

Vertical components:
  sounder ``sqrt(a_s² + (b_s·r)²)``; sound speed ``r·σ_c/c``; draft; settlement
  (a fifth of the applied value, at least 1 cm when a table is used); water level
  (gauge accuracy plus a term growing with distance from the nearest gauge) or GNSS
  height (the fix's ``v_acc`` or a default) and separation; attitude through the
  lever arm ``sqrt((f·σ_pitch)² + (s·σ_roll)²)``; the induced heave left uncorrected
  in water-level mode ``|d_z - d|`` and wave heave; lever-arm measurement.
Horizontal components (per axis): GNSS (``h_acc`` or a default); heading error times
the lever arm's level length; roll/pitch error times its down offset; lever-arm
measurement; latency uncertainty times speed.

Per node: the gridding's σ (kriging, cross-validated: it already holds the random,
per-ping part) combined with the *systematic* part of the soundings near the node
(sound speed, draft, settlement, water level or GNSS datum, separation, lever arm),
which averaging soundings does not reduce.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from missions.survey.corrections import Corrected

FloatArray = npt.NDArray[np.float64]

Z95_1D = 1.959964
Z95_2D = 2.447747


@dataclass(frozen=True, slots=True)
class TpuParams:
    """The components' 1σ values (defaults: a small survey boat, RTK, a single-beam sounder)."""

    sounder_a_m: float = 0.05
    sounder_b: float = 0.002
    temperature_c: float = 0.3  # of the logged water temperature
    sound_speed_model_mps: float = 0.5  # Marczak's fit, dissolved solids, pressure
    measured_sound_speed_mps: float = 1.0  # when the crew measured it
    draft_m: float = 0.02
    gauge_m: float = 0.01
    gauge_per_km_m: float = 0.01  # water-level interpolation, per km from the nearest gauge
    gnss_vertical_m: float = 0.05  # when the fix carries no v_acc
    separation_m: float = 0.02
    gnss_horizontal_m: float = 0.05  # when the fix carries no h_acc
    roll_pitch_deg: float = 0.2
    heading_deg: float = 0.5
    heave_m: float = 0.02  # waves, water-level mode only
    lever_arm_m: float = 0.01  # each axis, as measured on the boat
    latency_s: float = 0.02

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class SoundingTpu:
    """Per-sounding 1σ components and the 95 % totals."""

    components_v: dict[str, FloatArray]
    components_h: dict[str, FloatArray]
    tvu95_m: FloatArray
    thu95_m: FloatArray
    systematic_var_m2: FloatArray  # the part of σ_v² that gridding does not average out

    def summary(self) -> dict[str, dict[str, float]]:
        """Median of each 1σ component (m), for the report."""
        out: dict[str, dict[str, float]] = {"vertical": {}, "horizontal": {}}
        for k, v in self.components_v.items():
            out["vertical"][k] = float(np.nanmedian(v)) if len(v) else float("nan")
        for k, v in self.components_h.items():
            out["horizontal"][k] = float(np.nanmedian(v)) if len(v) else float("nan")
        return out


SYSTEMATIC = ("sound_speed", "draft", "settlement", "water_level", "gnss_datum", "separation", "lever_arm")


def sounding_tpu(
    c: Corrected,
    params: TpuParams | None = None,
    *,
    measured_sound_speed: bool = False,
    v_acc_m: FloatArray | None = None,
    h_acc_m: FloatArray | None = None,
    distance_to_gauge_m: FloatArray | None = None,
    dcdt_mps_per_c: FloatArray | None = None,
) -> SoundingTpu:
    """The TPU of every corrected sounding."""
    p = params or TpuParams()
    inp = c.inputs
    n = c.n
    r = c.range_m
    f, s, d = (float(v) for v in inp.setup.lever_arm_m)
    cv: dict[str, FloatArray] = {}
    cv["sounder"] = np.sqrt(p.sounder_a_m ** 2 + (p.sounder_b * r) ** 2)
    if measured_sound_speed:
        sig_c = np.full(n, p.measured_sound_speed_mps)
    else:
        slope = dcdt_mps_per_c if dcdt_mps_per_c is not None else np.full(n, 4.0)
        sig_c = np.hypot(slope * p.temperature_c, p.sound_speed_model_mps)
    cv["sound_speed"] = r * sig_c / np.asarray(inp.sound_speed_mps, float)
    rp = np.radians(p.roll_pitch_deg)
    cv["attitude"] = np.full(n, float(np.hypot(f * rp, s * rp)))
    cv["lever_arm"] = np.full(n, p.lever_arm_m)
    if inp.vertical == "gnss":
        v = np.asarray(v_acc_m, float) if v_acc_m is not None else np.full(n, np.nan)
        cv["gnss_datum"] = np.where(np.isfinite(v) & (v > 0), v, p.gnss_vertical_m)
        cv["separation"] = np.full(n, p.separation_m)
    else:
        cv["draft"] = np.full(n, p.draft_m)
        sett = np.abs(c.settlement_m)
        cv["settlement"] = np.where(sett > 0, np.maximum(0.2 * sett, 0.01), 0.0) if inp.settlement_table else np.zeros(n)
        dist_km = (np.asarray(distance_to_gauge_m, float) / 1000.0) if distance_to_gauge_m is not None else np.zeros(n)
        if inp.vertical == "water_level":
            cv["water_level"] = np.hypot(p.gauge_m, p.gauge_per_km_m * dist_km)
        cv["induced_heave"] = np.abs(c.lever_down_m - d)
        cv["heave"] = np.full(n, p.heave_m)
    var_v = sum(v ** 2 for v in cv.values())
    sys_v = sum(cv[k] ** 2 for k in SYSTEMATIC if k in cv)
    ch: dict[str, FloatArray] = {}
    hh = np.asarray(h_acc_m, float) if h_acc_m is not None else np.full(n, np.nan)
    ch["gnss"] = np.where(np.isfinite(hh) & (hh > 0), hh, p.gnss_horizontal_m)
    level_arm = float(np.hypot(f, s))
    ch["heading"] = np.full(n, level_arm * np.radians(p.heading_deg) / np.sqrt(2.0))
    ch["roll_pitch"] = np.full(n, abs(d) * rp)
    ch["lever_arm"] = np.full(n, p.lever_arm_m)
    ch["latency"] = p.latency_s * np.asarray(inp.speed_mps, float)
    var_h = sum(v ** 2 for v in ch.values())
    return SoundingTpu(
        components_v=cv, components_h=ch,
        tvu95_m=Z95_1D * np.sqrt(np.asarray(var_v, float)),
        thu95_m=Z95_2D * np.sqrt(np.asarray(var_h, float)),
        systematic_var_m2=np.asarray(sys_v, float) * np.ones(n),
    )


def node_tpu(
    node_x: FloatArray,
    node_y: FloatArray,
    grid_sigma_m: FloatArray,
    sx: FloatArray,
    sy: FloatArray,
    tpu: SoundingTpu,
    *,
    k: int = 16,
) -> tuple[FloatArray, FloatArray]:
    """(TVU95, THU95) per node: ``1.96·sqrt(σ_grid² + mean σ_sys²)`` of the ``k`` nearest
    soundings, and the mean THU95 of those soundings."""
    from scipy.spatial import cKDTree

    out_v = np.full(len(node_x), np.nan)
    out_h = np.full(len(node_x), np.nan)
    ok = np.isfinite(grid_sigma_m)
    if not ok.any() or len(sx) == 0:
        return out_v, out_h
    tree = cKDTree(np.column_stack([sx, sy]))
    kk = min(k, len(sx))
    _, idx = tree.query(np.column_stack([node_x[ok], node_y[ok]]), k=kk)
    idx = np.asarray(idx).reshape(int(ok.sum()), kk)
    sys_var = tpu.systematic_var_m2[idx].mean(axis=1)
    out_v[ok] = Z95_1D * np.sqrt(grid_sigma_m[ok] ** 2 + sys_var)
    out_h[ok] = tpu.thu95_m[idx].mean(axis=1)
    return out_v, out_h
