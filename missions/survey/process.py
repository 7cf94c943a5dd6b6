"""From logs to a hydrographic product: corrections, TPU, QC, grid, S-44 (docs/survey.md).

``process`` turns the logs (``logs.SurveyLog`` + ``sensors.SensorLog``) and the
datum options into corrected soundings with their TPU, spikes flagged and every
warning and lineage step listed; ``grid_product`` grids the accepted soundings'
bed elevations and combines the grid's σ with the soundings' TPU per node.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from missions.survey import corrections as cor
from missions.survey import qc as qcm
from missions.survey import s44
from missions.survey.errors import SurveyInputError
from missions.survey.frame import UtmFrame
from missions.survey.gauges import Gauge, chainage, level_at, read_gauge
from missions.survey.logs import SurveyLog
from missions.survey.plans import SurveyPlan
from missions.survey.sensors import SensorLog
from missions.survey.tpu import SoundingTpu, TpuParams, node_tpu, sounding_tpu

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Temperatures are interpolated between /water/temperature samples at most this far apart.
MAX_TEMPERATURE_GAP_S = 120.0
#: GNSS heights are interpolated between /gnss/raw samples at most this far apart.
MAX_GNSS_GAP_S = 2.0


@dataclass(frozen=True, slots=True)
class DatumOptions:
    vertical: Literal["water_level", "gnss", "none"] = "none"
    gauges: tuple[str, ...] = ()
    separation_m: float | None = None
    separation_grid: str | None = None
    datum_name: str = ""
    sound_speed_mps: float | None = None  # overrides the log's measured speed and temperature
    settlement_table: tuple[tuple[float, float], ...] | None = None
    tpu: TpuParams = field(default_factory=TpuParams)
    switches: cor.CorrectionSwitches = field(default_factory=cor.CorrectionSwitches)
    spike_window: int = 21
    spike_k: float = 3.5
    gauge_max_gap_s: float = 3600.0
    gauge_max_jump_m: float = 0.25

    @property
    def datum_label(self) -> str:
        if self.datum_name:
            return self.datum_name
        return {"water_level": "gauge datum", "gnss": "ellipsoid minus separation", "none": "water surface"}[self.vertical]


@dataclass(frozen=True, slots=True)
class Processed:
    frame: UtmFrame
    corrected: cor.Corrected
    tpu: SoundingTpu
    lon: FloatArray  # transducer
    lat: FloatArray
    piece: IntArray  # track pieces (file, and gaps) for the spike filter and crossings
    rejected: BoolArray
    rejections: list[qcm.Rejection]
    warnings: list[str]
    lineage: list[str]
    corrections: dict[str, object]  # every correction with its values, for the report
    options: DatumOptions
    files: tuple[str, ...]
    gauges: tuple[Gauge, ...] = ()

    @property
    def accepted(self) -> BoolArray:
        out: BoolArray = ~self.rejected
        return out


def _interp_gap(t_src: IntArray, v: FloatArray, t: IntArray, max_gap_s: float) -> tuple[FloatArray, BoolArray]:
    ok_src = np.isfinite(v)
    ts, vs = t_src[ok_src], v[ok_src]
    if len(ts) < 2:
        return np.full(len(t), np.nan), np.zeros(len(t), bool)
    base = ts[0]
    out = np.interp((t - base).astype(float), (ts - base).astype(float), vs)
    i = np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)
    gap = max_gap_s * 1e9
    inside = (t >= ts[0]) & (t <= ts[-1]) & ((ts[i] - ts[i - 1]) <= gap)
    # Just past either end the end value is held, up to the same gap.
    ends = ((t < ts[0]) & (ts[0] - t <= gap)) | ((t > ts[-1]) & (t - ts[-1] <= gap))
    return out, inside | ends


def _pieces(t_ns: IntArray, run: IntArray, x: FloatArray, y: FloatArray) -> IntArray:
    if len(t_ns) < 2:
        return np.zeros(len(t_ns), np.int64)
    brk = (np.diff(run) != 0) | (np.diff(t_ns) > 2e9) | (np.hypot(np.diff(x), np.diff(y)) > 20.0)
    out: IntArray = np.r_[0, np.cumsum(brk)].astype(np.int64)
    return out


def process(log: SurveyLog, sensors: SensorLog, plan: SurveyPlan | None, opts: DatumOptions) -> Processed:
    warnings: list[str] = []
    if len(sensors.sounding_t_ns) != len(log.sounding_t_ns) or not np.array_equal(
        sensors.sounding_t_ns, log.sounding_t_ns
    ):
        raise SurveyInputError(f"{', '.join(log.files)}: /depth read twice gave different soundings")
    setups = [s for s in sensors.setups if s is not None]
    if not setups:
        raise SurveyInputError(
            f"{', '.join(log.files)}: no riverine.survey_setup metadata (lever arm, draft, sounder speed): "
            "a log recorded before issue 21 cannot be corrected"
        )
    setup = setups[0]
    for other in setups[1:]:
        if replace(other, source=setup.source) != setup:
            raise SurveyInputError(f"{other.source}: the boat's setup differs from {setup.source}'s; process them apart")
    ok = log.sounding_ok & np.isfinite(sensors.raw_depth_m)
    if not ok.any():
        raise SurveyInputError(f"{', '.join(log.files)}: no valid sounding with a raw depth")
    idx = np.flatnonzero(ok)
    t = log.sounding_t_ns[idx]
    lon_a, lat_a = log.longitude[idx], log.latitude[idx]
    frame = UtmFrame.for_lonlat(float(np.median(lon_a)), float(np.median(lat_a)))
    xa, ya = frame.to_xy(lon_a, lat_a)
    run = log.sounding_run[idx]
    piece = _pieces(t, run, xa, ya)
    speed = np.zeros(len(t))
    for pc in np.unique(piece):
        s = piece == pc
        speed[s] = cor.speed_over_ground(t[s], xa[s], ya[s])
    reasons: dict[int, str] = {}
    lineage: list[str] = []
    info: dict[str, object] = {"setup": {
        "antenna_to_transducer_m": list(setup.lever_arm_m),
        "antenna_height_above_waterline_m": setup.antenna_height_above_waterline_m,
        "transducer_draft_m": setup.transducer_draft_m,
        "sounder_sound_speed_mps": setup.sounder_sound_speed_mps,
        "sound_speed_mps": setup.sound_speed_mps, "sounder_latency_s": setup.sounder_latency_s,
        "source": setup.source,
    }}
    # Attitude.
    a = sensors.attitude
    lever_used = any(abs(v) > 0 for v in setup.lever_arm_m)
    roll, pitch, head, att_ok = cor.attitude_at(
        a.t_ns, a.values["roll_deg"], a.values["pitch_deg"], a.values["heading_deg"], t
    )
    if lever_used and opts.switches.lever_arm:
        if len(a.t_ns) < 2:
            raise SurveyInputError(
                f"{', '.join(log.files)}: no {len(a.t_ns)}-sample /attitude to rotate the lever arm "
                f"{list(setup.lever_arm_m)} m with"
            )
        for i in np.flatnonzero(~att_ok):
            reasons[int(i)] = "no attitude within 1 s of the sounding"
    conv = cor.meridian_convergence_deg(frame.epsg, lon_a, lat_a)
    lineage.append(
        f"lever arm: antenna to transducer {list(setup.lever_arm_m)} m (forward, starboard, down) rotated by "
        f"roll, pitch and heading from /attitude ({len(a.t_ns)} samples), meridian convergence "
        f"{float(np.median(conv)):.3f} deg" if opts.switches.lever_arm else "lever arm: NOT applied (switched off)"
    )
    # Sound speed.
    measured = opts.sound_speed_mps if opts.sound_speed_mps is not None else setup.sound_speed_mps
    dcdt = None
    if measured is not None:
        if not 1300 <= measured <= 1700:
            raise SurveyInputError(f"--sound-speed: {measured} m/s: expected 1300-1700 m/s")
        c = np.full(len(t), float(measured))
        temp = np.full(len(t), np.nan)
        lineage.append(f"sound speed: measured {measured:.1f} m/s; raw ranges rescaled from the sounder's "
                       f"{setup.sounder_sound_speed_mps:.1f} m/s")
    else:
        tt = sensors.temperature
        temp, tok = _interp_gap(tt.t_ns, tt.values["temperature_c"], t, MAX_TEMPERATURE_GAP_S)
        dtemp = sensors.sounding_temperature_c[idx]
        use_depth = ~tok & np.isfinite(dtemp)
        temp = np.where(use_depth, dtemp, temp)
        have = tok | use_depth
        if not have.any():
            if opts.switches.sound_speed:
                raise SurveyInputError(
                    f"{', '.join(log.files)}: no water temperature (/water/temperature and /depth temperature_c "
                    "are empty) and no measured sound speed: give --sound-speed M/S"
                )
            temp = np.full(len(t), 10.0)
        elif not have.all():
            for i in np.flatnonzero(~have):
                reasons.setdefault(int(i), "no water temperature within 2 min of the sounding")
            temp = np.where(have, temp, np.nanmedian(temp[have]))
        c = cor.sound_speed_from_temperature(temp)
        dcdt = (cor.sound_speed_from_temperature(np.clip(temp + 0.5, 0, 95))
                - cor.sound_speed_from_temperature(np.clip(temp - 0.5, 0, 95)))
        lineage.append(
            f"sound speed: Marczak (1997) fresh water from the logged temperature "
            f"{np.nanmin(temp):.2f}..{np.nanmax(temp):.2f} °C -> {c.min():.1f}..{c.max():.1f} m/s; raw ranges "
            f"rescaled from the sounder's {setup.sounder_sound_speed_mps:.1f} m/s"
            if opts.switches.sound_speed else "sound speed: NOT applied (switched off)"
        )
    info["sound_speed"] = {"measured_mps": measured, "temperature_c_min": float(np.nanmin(temp)) if np.isfinite(temp).any() else None,
                           "temperature_c_max": float(np.nanmax(temp)) if np.isfinite(temp).any() else None,
                           "speed_mps_min": float(c.min()), "speed_mps_max": float(c.max()),
                           "sounder_assumed_mps": setup.sounder_sound_speed_mps, "equation": "Marczak 1997 (0-95 °C)"}
    if setup.transducer_draft_m is None and opts.vertical != "gnss":
        warnings.append(f"{setup.source}: transducer_draft_m is null: a draft of 0 m is used")
    lineage.append(
        f"draft: {setup.transducer_draft_m or 0.0:.3f} m" + (
            f"; settlement/squat by speed from the table {list(opts.settlement_table)}" if opts.settlement_table else "")
        if opts.switches.draft else "draft: NOT applied (switched off)")
    # Vertical reference.
    wl = h_ell = sep = None
    dist_gauge = None
    v_acc = h_acc = None
    gauges: list[Gauge] = []
    g = sensors.gnss
    if len(g.t_ns) >= 2:
        h_acc, _ = _interp_gap(g.t_ns, g.values["h_acc_m"], t, MAX_GNSS_GAP_S)
        v_acc, _ = _interp_gap(g.t_ns, g.values["v_acc_m"], t, MAX_GNSS_GAP_S)
    if opts.vertical == "water_level":
        if not opts.gauges:
            raise SurveyInputError("--gauge: the water-level reference needs at least one gauge file")
        for path in opts.gauges:
            gg, w = read_gauge(path, max_gap_s=opts.gauge_max_gap_s, max_jump_m=opts.gauge_max_jump_m)
            gauges.append(gg)
            warnings.extend(w)
        gx, gy = frame.to_xy(np.asarray([q.longitude for q in gauges]), np.asarray([q.latitude for q in gauges]))
        centre = _centreline(plan, frame, gx, gy)
        gch = np.asarray([q.chainage_m if q.chainage_m is not None else float(chainage(centre, gx[i:i + 1], gy[i:i + 1])[0])
                          for i, q in enumerate(gauges)], float)
        sx, sy = cor.transducer_xy(xa, ya, *cor.rotate_body_to_ned(setup.lever_arm_m, roll, pitch, head)[:2], conv)
        sch = chainage(centre, sx, sy)
        given = [q.chainage_m is not None for q in gauges]
        if any(given) and not all(given):
            raise SurveyInputError("--gauge: give a chainage in every gauge's header or in none")
        if all(given) and len(gauges) >= 2:
            # The headers' chainages are another origin (and scale) along the river: map
            # ours onto theirs through the gauges, so soundings and gauges share one axis.
            own = chainage(centre, gx, gy)
            i0, i1 = int(np.argmin(own)), int(np.argmax(own))
            if own[i1] - own[i0] > 1.0:
                scale = (gch[i1] - gch[i0]) / (own[i1] - own[i0])
                sch = gch[i0] + (sch - own[i0]) * scale
        wl, w = level_at(gauges, gch, t, sch)
        warnings.extend(w)
        dist_gauge = np.min(np.abs(sch[:, None] - gch[None, :]), axis=1)
        lineage.append(
            "water level: " + ", ".join(f"gauge {q.name!r} ({Path(q.source).name}, chainage {gch[i] + 0.0:.0f} m)"
                                        for i, q in enumerate(gauges))
            + f", interpolated in time and linearly along the centreline; levels {wl.min():.3f}..{wl.max():.3f} m"
            if opts.switches.vertical else "water level: NOT applied (switched off: one level for the whole run)"
        )
        info["water_level"] = {"gauges": [{"name": q.name, "file": q.source, "lat": q.latitude, "lon": q.longitude,
                                           "chainage_m": float(gch[i]), "readings": len(q.t_ns),
                                           "level_min_m": float(q.level_m.min()), "level_max_m": float(q.level_m.max())}
                                          for i, q in enumerate(gauges)],
                               "level_min_m": float(wl.min()), "level_max_m": float(wl.max())}
    elif opts.vertical == "gnss":
        if len(g.t_ns) < 2:
            raise SurveyInputError(f"{', '.join(log.files)}: no /gnss/raw heights for the GNSS vertical reference")
        h_ell, hok = _interp_gap(g.t_ns, g.values["alt_ellipsoid_m"], t, MAX_GNSS_GAP_S)
        if not hok.any():
            raise SurveyInputError(
                f"{', '.join(log.files)}: /gnss/raw has no alt_ellipsoid_m near the soundings "
                "(the autopilot did not send it): use --gauge instead"
            )
        for i in np.flatnonzero(~hok):
            reasons.setdefault(int(i), "no GNSS ellipsoid height within 2 s")
        h_ell = np.where(hok, h_ell, np.nanmedian(h_ell[hok]))
        if opts.separation_grid:
            from missions.survey.separation import read_separation_grid

            grid = read_separation_grid(opts.separation_grid)
            sep = grid.at(lon_a, lat_a)
            sep_text = f"separation from the grid {opts.separation_grid} ({sep.min():.3f}..{sep.max():.3f} m)"
        elif opts.separation_m is not None:
            sep = np.full(len(t), float(opts.separation_m))
            sep_text = f"separation {opts.separation_m:.3f} m (constant)"
        else:
            raise SurveyInputError("--gnss-heights: give --separation M or --separation-grid FILE (datum = ellipsoid - N)")
        lineage.append(
            f"vertical: GNSS ellipsoid heights of the antenna (/gnss/raw, {len(g.t_ns)} fixes) minus the lever arm's "
            f"down component at the sounding's attitude; {sep_text}"
            if opts.switches.vertical else "vertical: GNSS heights NOT applied (switched off: one height)"
        )
        info["gnss"] = {"fixes": len(g.t_ns), "separation": sep_text,
                        "v_acc_median_m": float(np.nanmedian(v_acc)) if v_acc is not None and np.isfinite(v_acc).any() else None}
    inp = cor.CorrectionInputs(
        t_ns=t, x_antenna=xa, y_antenna=ya, raw_range_m=sensors.raw_depth_m[idx], speed_mps=speed,
        roll_deg=roll, pitch_deg=pitch, heading_deg=head, convergence_deg=conv, sound_speed_mps=c,
        setup=setup, vertical=opts.vertical, water_level_m=wl, antenna_ellipsoid_h_m=h_ell,
        separation_m=sep, settlement_table=opts.settlement_table,
    )
    corrected = cor.apply_corrections(inp, opts.switches)
    tp = sounding_tpu(corrected, opts.tpu, measured_sound_speed=measured is not None, v_acc_m=v_acc, h_acc_m=h_acc,
                      distance_to_gauge_m=dist_gauge, dcdt_mps_per_c=dcdt)
    z = corrected.bed_elevation_m if opts.vertical != "none" else -corrected.depth_below_surface_m
    rej, med, sig = qcm.spikes(z, piece, window=opts.spike_window, k=opts.spike_k)
    rejections = qcm.rejections(t, z, rej, med, sig, opts.spike_k)
    for k, why in sorted(reasons.items()):
        rej[k] = True
        rejections.append(qcm.Rejection(k, int(t[k]), float(z[k]), float("nan"), why))
    rejections.sort(key=lambda r: r.index)
    lineage.append(f"QC: Hampel spike filter (moving median ± {opts.spike_k:g} x 1.4826 MAD, window "
                   f"{opts.spike_window}): {int(rej.sum())} of {len(t)} soundings rejected, listed with reasons")
    lon_t, lat_t = frame.to_lonlat(corrected.x, corrected.y)
    return Processed(frame, corrected, tp, lon_t, lat_t, piece, rej, rejections, warnings, lineage, info, opts,
                     log.files, tuple(gauges))


def _centreline(plan: SurveyPlan | None, frame: UtmFrame, gx: FloatArray, gy: FloatArray):  # type: ignore[no-untyped-def]
    from shapely.geometry import LineString, Polygon

    if len(gx) < 2:
        return LineString([(gx[0] - 1.0, gy[0]), (gx[0] + 1.0, gy[0])])
    if plan is not None:
        from missions.river.medial import MedialGraph

        water = frame.geometry_to_xy(plan.water_wgs84)
        polys = [water] if isinstance(water, Polygon) else list(getattr(water, "geoms", []))
        if polys:
            poly = max(polys, key=lambda p: p.area)
            order = np.argsort(gx)
            a = (float(gx[order[0]]), float(gy[order[0]]))
            b = (float(gx[order[-1]]), float(gy[order[-1]]))
            path = MedialGraph.build(poly).path(a, b)
            pts = np.vstack([[a], path, [b]])
            if len(pts) >= 2:
                return LineString(pts)
    order = np.argsort(gx)
    return LineString(np.column_stack([gx[order], gy[order]]))


@dataclass(frozen=True, slots=True)
class Product:
    """The gridded product: node centres north row first, like ``GridSpec``."""

    processed: Processed
    spec: object  # gridding.GridSpec
    elevation_m: FloatArray
    grid_sigma_m: FloatArray
    tvu95_m: FloatArray
    thu95_m: FloatArray
    depth_m: FloatArray  # below the water surface at the node (for S-44)
    order_index: IntArray
    s44: dict[str, object]
    water_xy: object
    track_xy: object
    #: The kriged surface out to ``max_distance_m`` (the picture's faded layer): between the
    #: lines, where no sounding supports a node, it is interpolation, not the product.
    interpolated_m: FloatArray | None = None
    support_m: float = 0.0  # a node is in the product when a sounding lies this close
    interpolated_tvu95_m: FloatArray | None = None  # the node TVU95 of ``interpolated_m``
    interpolated_depth_m: FloatArray | None = None  # its depth below the surface

    @property
    def lineage(self) -> list[str]:
        """The corrections applied, then how the grid was made (for the BAG and the report)."""
        n = int(np.isfinite(self.elevation_m).sum())
        m = int(np.isfinite(self.interpolated_m).sum()) if self.interpolated_m is not None else n
        spec: Any = self.spec
        return [*self.processed.lineage,
                f"grid: {spec.resolution_m:g} m nodes, local ordinary kriging of the accepted soundings; "
                f"a node is in the product when a sounding lies within {self.support_m:g} m of it "
                f"({n} of {m} kriged nodes; the rest, between the lines, is interpolation and is left "
                f"out); node TVU95 = 1.96 sqrt(kriging sigma^2 + systematic sigma^2)"]


#: A node is in the datum product when an accepted sounding lies within this many node
#: spacings of its centre (docs/survey.md, "Which nodes the product claims").
SUPPORT_NODES = 1.0


def grid_product(pr: Processed, plan: SurveyPlan | None, *, resolution_m: float = 2.0, k: int = 32,
                 max_distance_m: float = 20.0, support_m: float | None = None,
                 progress: Callable[[int, int], None] | None = None) -> Product:
    """The bed on the datum at nodes of ``resolution_m``: kriged out to ``max_distance_m``
    from the soundings (``interpolated_m``, for the picture), and in the product
    (elevation, TVU, THU, S-44) only where a sounding lies within ``support_m`` (default
    :data:`SUPPORT_NODES` × the resolution) — the nodes the soundings support."""
    import shapely
    from scipy.spatial import cKDTree

    from missions.survey.depthmap import TRACK_ONLY_HALF_WIDTH_M, track_lines
    from missions.survey.gridding import GridSpec, grid_depth

    c = pr.corrected
    acc = pr.accepted
    x, y = c.x[acc], c.y[acc]
    surface = pr.options.vertical != "none"
    z = c.bed_elevation_m[acc] if surface else -c.depth_below_surface_m[acc]
    ref = float(np.nanmax(z)) + 1.0
    track = track_lines(x, y, c.inputs.t_ns[acc], pr.piece[acc], max_gap_s=2.0, max_jump_m=20.0)
    water = pr.frame.geometry_to_xy(plan.water_wgs84) if plan is not None else track.buffer(TRACK_ONLY_HALF_WIDTH_M)
    minx, miny, maxx, maxy = water.bounds
    spec = GridSpec.covering(minx, miny, maxx, maxy, resolution_m)
    gx, gy = spec.centres()
    mask = shapely.contains_xy(water, gx, gy)
    g = grid_depth(x, y, ref - z, spec, mask, k=k, max_distance_m=max_distance_m, progress=progress)
    elev = ref - g.depth_m
    tvu, thu = node_tpu(gx.ravel(), gy.ravel(), g.sigma_m.ravel(), x, y,
                        _subset_tpu(pr.tpu, acc))
    ok = np.isfinite(elev.ravel())
    depth = np.full(elev.size, np.nan)
    support = float(SUPPORT_NODES * resolution_m if support_m is None else support_m)
    supported = np.zeros(elev.size, bool)
    if ok.any():
        tree = cKDTree(np.column_stack([x, y]))
        dist, nn = tree.query(np.column_stack([gx.ravel()[ok], gy.ravel()[ok]]), k=min(8, len(x)))
        nn = np.asarray(nn).reshape(int(ok.sum()), -1)
        surf = (c.water_surface_m[acc] if surface else np.zeros(len(x)))[nn].mean(axis=1)
        depth[ok] = surf - elev.ravel()[ok]
        supported[ok] = np.asarray(dist).reshape(int(ok.sum()), -1)[:, 0] <= support
    interpolated = elev.copy()
    interpolated_tvu = tvu.reshape(elev.shape).copy()
    interpolated_depth = depth.reshape(elev.shape).copy()
    elev = np.where(supported.reshape(elev.shape), elev, np.nan)
    tvu = np.where(supported, tvu, np.nan)
    thu = np.where(supported, thu, np.nan)
    depth = np.where(supported, depth, np.nan)
    order_idx = s44.classify(depth, tvu, thu).reshape(elev.shape)
    summary = s44.survey_summary(depth, tvu, thu)
    return Product(pr, spec, elev, g.sigma_m, tvu.reshape(elev.shape), thu.reshape(elev.shape),
                   depth.reshape(elev.shape), order_idx, summary, water, track, interpolated, support,
                   interpolated_tvu, interpolated_depth)


def _subset_tpu(t: SoundingTpu, sel: BoolArray) -> SoundingTpu:
    return SoundingTpu({k: v[sel] for k, v in t.components_v.items()}, {k: v[sel] for k, v in t.components_h.items()},
                       t.tvu95_m[sel], t.thu95_m[sel], t.systematic_var_m2[sel])


def crossline_check(pr: Processed, order: str = "Special") -> tuple[list[qcm.Crossing], dict[str, object]]:
    c = pr.corrected
    acc = pr.accepted
    surface = pr.options.vertical != "none"
    z = (c.bed_elevation_m if surface else -c.depth_below_surface_m)[acc]
    cs = qcm.crossings(c.x[acc], c.y[acc], z, c.depth_below_surface_m[acc], c.inputs.t_ns[acc], pr.piece[acc],
                       order=order)
    return cs, dict(qcm.crossing_stats(cs, order))
