"""What ``riverine demo`` reports: the run's MCAP files read back (distance, duration,
soundings, coverage achieved) and the track drawn over the plan; then the corrected
product (:func:`corrected_product`): bed elevations on the gauges' datum with their TVU
(GeoTIFF + BAG), the crossline check, the S-44 orders met, the HTML report, and the
product scored against the simulator's own bed.

Standard library only at module level (``riverine --help`` imports the command that
imports this); shapely, matplotlib and the MCAP reader load inside :func:`summarise`.
"""

from __future__ import annotations

import collections
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from onboard.common.errors import OnboardError


class DemoError(OnboardError):
    """The demo could not run (a part failed); the message says which and where."""

    exit_code = 1



@dataclass(frozen=True, slots=True)
class DemoSummary:
    river: str
    attribution: str
    plan: str
    pattern: str
    planned_length_m: float
    planned_coverage_pct: float | None
    distance_m: float
    duration_s: float
    simulated_duration_s: float
    wall_s: float
    soundings: int
    valid_soundings: int
    depth_min_m: float | None
    depth_max_m: float | None
    coverage_pct: float
    fixes: int
    events: int
    mcap: list[str]
    picture: str
    config: str
    daemon_log: str
    daemon_exit: int
    #: The corrected product (:func:`corrected_product`), None when not made.
    product: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def format_summary(s: DemoSummary) -> str:
    cov = f"{s.planned_coverage_pct:.1f} %" if s.planned_coverage_pct is not None else "n/a"
    depth = (f"{s.depth_min_m:.1f}-{s.depth_max_m:.1f} m" if s.depth_min_m is not None
             and s.depth_max_m is not None else "n/a")
    lines = [
        f"Survey of {s.river} ({s.pattern}, plan {s.planned_length_m:.0f} m, "
        f"planned coverage {cov})",
        f"  distance   {s.distance_m:8.0f} m",
        f"  duration   {s.simulated_duration_s / 60:8.1f} min at the boat (simulated clock; "
        f"{s.duration_s:.0f} s here, {s.wall_s:.0f} s for the whole demo)",
        f"  soundings  {s.soundings:8d} ({s.valid_soundings} valid, depth {depth})",
        f"  coverage   {s.coverage_pct:8.1f} % of the river (track swept at the pass spacing)",
        f"  fixes      {s.fixes:8d}; mission events {s.events}",
        f"  MCAP       {', '.join(s.mcap)}",
        f"  picture    {s.picture}",
        f"  config     {s.config}; daemon log {s.daemon_log} (exit {s.daemon_exit})",
        f"  map data   {s.attribution}",
    ]
    if s.product is not None:
        lines += format_product(s.product)
    return "\n".join(lines)


def format_product(p: dict[str, Any]) -> list[str]:
    """The corrected product's lines of the summary."""
    def m(v: Any, fmt: str = "+.3f") -> str:
        return "n/a" if v is None else f"{v:{fmt}} m"

    cx = p["crosslines"]
    s44 = p["s44"]
    pct = s44["pct_meeting"]
    tr = p["truth"]
    cross = (f"{cx['crossings']} crossings, {cx['within_pct']:.0f} % within {cx['order']} TVU; "
             f"mean {m(cx['mean_m'])}, sigma {m(cx['sigma_m'], '.3f')}, 95 % of |d| <= "
             f"{m(cx['abs_p95_m'], '.3f')}" if cx["crossings"] else "no crossings")
    return [
        f"Corrected product (bed elevation on the {p['vertical_datum']}, "
        f"EPSG:{p['epsg']}, {p['resolution_m']:g} m nodes)",
        f"  soundings  {p['soundings']:8d} corrected ({p['rejected']} rejected, listed in the report)",
        *(f"    {c}" for c in p["lineage"]),
        f"  bed        {p['elevation_min_m']:.2f}..{p['elevation_max_m']:.2f} m at {p['nodes']} nodes "
        f"within {p['support_m']:g} m of a sounding (of {p['nodes_interpolated']} kriged), "
        f"median TVU95 {p['tvu95_median_m']:.3f} m",
        f"  crosslines {cross}",
        f"  S-44       nodes meeting Exclusive {pct['Exclusive']:.0f} %, Special {pct['Special']:.0f} %, "
        f"1a {pct['1a']:.0f} %; 95 % meet {s44['order_met_by_95pct_of_nodes']}, every node "
        f"{s44['order_met_by_all_nodes']} (uncertainty only: single-beam claims at most "
        f"1b as a survey -> {s44['single_beam_survey_order']})",
        f"  vs truth   {tr['nodes']} nodes vs the simulator's bed: median |error| "
        f"{tr['abs_error_median_m']:.3f} m; {tr['within_special_pct']:.1f} % within Special TVU, "
        f"{tr['within_tvu95_pct']:.1f} % within their own TVU95",
        f"  files      {p['geotiff']}, {p['bag']}",
        f"  report     {p['report']}",
        f"  picture    {p['picture']}",
        f"  again      {p['command']}",
    ]


def summarise(out: Path, map_path: Path, plan_path: Path, plan: dict[str, Any],
              metrics: dict[str, Any], attribution: str, simulated_s: float, wall_s: float,
              spacing_m: float, daemon_log: Path, daemon_exit: int,
              cfg_path: Path) -> DemoSummary:
    """Read the run's MCAP back: distance, duration, soundings, coverage; draw the PNG."""
    from shapely.geometry import LineString, shape

    from missions.river.geo import LocalProjection
    from onboard.recorder.catalog import iter_topic

    files = sorted((out / "data" / "logs").glob("*.mcap"))
    runs = [f for f in files if "_idle" not in f.name]
    if not runs:
        raise DemoError(f"no MCAP file under {out / 'data' / 'logs'}")
    fixes: list[tuple[int, float, float]] = []
    mono: list[int] = []  # receipt times: this computer's clock (log times are the GPS's)
    depths: list[tuple[float, float, float]] = []
    soundings = 0
    events = 0
    for f in runs:
        for t, msg in iter_topic(f, "/gps/fix"):
            fixes.append((t, float(msg["longitude"]), float(msg["latitude"])))
            mono.append(int(msg["t_mono_ns"]))
        for _t, msg in iter_topic(f, "/depth"):
            soundings += 1
            if msg.get("valid") and msg.get("latitude") is not None:
                depths.append((float(msg["longitude"]), float(msg["latitude"]),
                               float(msg["depth_m"])))
        events += sum(1 for _ in iter_topic(f, "/mission/events"))
    if len(fixes) < 2:
        raise DemoError(f"{runs[0].name}: fewer than two GPS fixes recorded")
    water = shape(json.loads(map_path.read_text())["features"][0]["geometry"])
    c = water.centroid
    proj = LocalProjection(c.x, c.y)
    w_local = proj.geometry_to_local(water)
    xy = [proj.to_local(lon, lat) for _t, lon, lat in fixes]
    track = LineString([(float(x), float(y)) for x, y in xy])
    distance = track.length
    swept = track.buffer(spacing_m / 2, cap_style="flat").intersection(w_local)
    coverage = 100.0 * swept.area / w_local.area
    duration_s = (max(mono) - min(mono)) / 1e9
    picture = out / "demo.png"
    _draw(picture, w_local, proj, plan, track, depths, attribution)
    dvals = [d for *_ll, d in depths]
    return DemoSummary(
        river=str(map_path.name), attribution=attribution, plan=str(plan_path),
        pattern=str(plan.get("riverine", {}).get("pattern", "lcover")),
        planned_length_m=round(float(metrics.get("path_length_m") or _plan_length(plan, proj)), 1),
        planned_coverage_pct=metrics.get("covered_area_pct"),
        distance_m=round(distance, 1), duration_s=round(duration_s, 1),
        simulated_duration_s=round(simulated_s, 1), wall_s=round(wall_s, 1),
        soundings=soundings, valid_soundings=len(depths),
        depth_min_m=round(min(dvals), 2) if dvals else None,
        depth_max_m=round(max(dvals), 2) if dvals else None,
        coverage_pct=round(coverage, 1), fixes=len(fixes), events=events,
        mcap=[str(f) for f in runs], picture=str(picture), config=str(cfg_path),
        daemon_log=str(daemon_log), daemon_exit=daemon_exit)


def _plan_length(plan: dict[str, Any], proj: Any) -> float:
    """Length of the plan's path through its waypoints, m (when it carries no metrics)."""
    from shapely.geometry import LineString

    pts = [proj.to_local(float(it["params"][5]), float(it["params"][4]))
           for it in plan["mission"]["items"]]
    return float(LineString(pts).length) if len(pts) > 1 else 0.0


def _draw(path: Path, water: Any, proj: Any, plan: dict[str, Any], track: Any,
          depths: list[tuple[float, float, float]], attribution: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    polys = list(getattr(water, "geoms", [water]))
    for poly in polys:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="#cfe8f7", zorder=0)
        ax.plot(x, y, color="#4a90c2", lw=0.8, zorder=1)
        for hole in poly.interiors:
            hx, hy = hole.xy
            ax.fill(hx, hy, color="white", zorder=1)
    if depths:
        dxy = [proj.to_local(lon, lat) for lon, lat, _d in depths]
        sc = ax.scatter([p[0] for p in dxy], [p[1] for p in dxy], c=[d for *_x, d in depths],
                        s=9, cmap="viridis_r", zorder=2, label="soundings (placed)",
                        linewidths=0)
        fig.colorbar(sc, ax=ax, label="depth below surface, m", shrink=0.8)
    items = plan["mission"]["items"]
    pxy = [proj.to_local(float(it["params"][5]), float(it["params"][4])) for it in items]
    ax.plot([p[0] for p in pxy], [p[1] for p in pxy], "--", color="black", lw=0.9,
            label=f"plan ({len(items)} waypoints)", zorder=3)
    tx, ty = track.xy
    ax.plot(tx, ty, color="#d9480f", lw=0.8, label="track (recorded GPS fixes)", zorder=4)
    ax.plot(tx[0], ty[0], "o", color="green", zorder=5, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.legend(loc="best", fontsize=8)
    pattern = str(plan.get("riverine", {}).get("pattern", ""))
    pretty = {"lcover": "L-Cover", "zcover": "Z-Cover", "zcover-fixed": "fixed-angle Z-Cover",
              "tcover": "T-Cover"}.get(pattern, pattern or "survey")
    ax.set_title(f"riverine demo: recorded track over the {pretty} plan")
    fig.text(0.01, 0.01, f"Map: {attribution}", fontsize=7, color="#555555")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _truth_score(prod: Any, pr: Any, hydro: Any) -> dict[str, Any]:
    """The product's nodes scored against the simulator's bed (its bathymetry on the datum)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from missions.survey.s44 import ORDERS

    spec: Any = prod.spec
    gx, gy = spec.centres()
    ok = np.isfinite(prod.elevation_m)
    lon, lat = pr.frame.to_lonlat(gx[ok], gy[ok])
    err = prod.elevation_m[ok] - np.asarray(hydro.bed_elevation_lonlat(lon, lat), float)
    depth = prod.depth_m[ok]
    special = next(o for o in ORDERS if o.name == "Special")
    scored = np.isfinite(err) & np.isfinite(depth)
    acc = pr.accepted
    dist, _ = cKDTree(np.column_stack([pr.corrected.x[acc], pr.corrected.y[acc]])).query(
        np.column_stack([gx[ok], gy[ok]]))
    near = scored & (dist <= 5.0)

    def pct(sel: Any) -> float:
        return round(float(np.mean(sel)) * 100.0, 1) if sel.size else 0.0

    e, d, t = err[scored], depth[scored], prod.tvu95_m[ok][scored]
    truth = {
        "nodes": int(scored.sum()),
        "abs_error_median_m": round(float(np.median(np.abs(e))), 4) if e.size else None,
        "bias_m": round(float(np.median(e)), 4) if e.size else None,
        "within_special_pct": pct(np.abs(e) <= special.tvu_max(d)),
        "within_tvu95_pct": pct(np.abs(e) <= t),
        "nodes_within_5m": int(near.sum()),
        "within_special_within_5m_pct": pct(np.abs(err[near]) <= special.tvu_max(depth[near])),
    }
    return truth


def corrected_product(out: Path, runs: list[Path], gauges: list[Path], map_path: Path,
                      hydro: Any, *, sounder_accuracy: tuple[float, float] = (0.02, 0.005),
                      order: str = "Special") -> dict[str, Any]:
    """Issue 21's product from the demo's log and the simulator's gauges, as
    ``riverine survey map --gauge ... --bag`` and ``riverine survey report`` make it
    (the same functions, run once): corrections, TPU, spike filter, the kriged bed on the
    datum with its node TVU, the crossline check, S-44 per node, GeoTIFF, BAG, PNG and
    HTML. ``hydro`` is the simulator's :class:`~onboard.sim.bathymetry.Hydro` (the truth
    the product is scored against; a demo on the simulator can say how right it is).
    ``sounder_accuracy`` (1σ, m and fraction of depth) is the simulated sounder's
    specification (``riverine sim``: 0.02 m + 0.5 %), as a crew takes their sounder's."""
    import time
    from dataclasses import replace

    import numpy as np

    from drivers.shared.fileio import write_all
    from missions.survey import raster
    from missions.survey.bag import bag_bytes
    from missions.survey.boats import process_boats
    from missions.survey.cli import product_bag_grid
    from missions.survey.logs import read_logs
    from missions.survey.plans import plan_of_logs
    from missions.survey.process import DatumOptions, crossline_check, grid_product, process
    from missions.survey.report import html_report, product_png
    from missions.survey.sensors import read_sensors
    from missions.survey.tpu import TpuParams

    t0 = time.perf_counter()
    names = [str(f) for f in runs]
    log = read_logs(names)
    if not log.plans:
        raise DemoError(f"{runs[0]}: no plan attached to the log")
    plan = plan_of_logs(log.plans, [str(r) for r in runs])  # several boats' logs: their plans merged
    a, b = sounder_accuracy
    opts = DatumOptions(vertical="water_level", gauges=tuple(str(g) for g in gauges),
                        datum_name="gauge datum (simulated)",
                        tpu=replace(TpuParams(), sounder_a_m=a, sounder_b=b))
    sensors = read_sensors(names)
    pr = process_boats(names, log, plan, opts) if len(names) > 1 else process(log, sensors, plan, opts)
    # Nodes within half a line spacing of a sounding (survey map's rule, docs/survey.md).
    max_d = (plan.spacing_m or 10.0) / 2.0
    prod = grid_product(pr, plan, resolution_m=2.0, max_distance_m=max_d)
    cs, stats = crossline_check(pr, order)
    title = runs[0].stem
    png = product_png(prod, f"riverine demo: the corrected product ({title})", cs)
    report = html_report(prod, crossings=stats, png=png, logs=names,
                         config=sensors.setup_raw[0] if sensors.setup_raw else {},
                         extra={"plan": plan.source, "gauges": [str(g) for g in gauges]})
    tif, bag = out / "bed.tif", out / "bed.bag"
    html, pic = out / "report.html", out / "bed.png"
    write_all([
        (tif, raster.geotiff_bands_bytes(prod.spec, pr.frame.epsg, pr.frame.name,
                                         [("elevation_m", prod.elevation_m), ("tvu95_m", prod.tvu95_m)])),
        (bag, bag_bytes(product_bag_grid(prod, title))),
        (pic, png), (html, report),
    ])
    truth = _truth_score(prod, pr, hydro)
    est = np.isfinite(prod.elevation_m)
    gauge_args = " ".join(f"--gauge {g}" for g in gauges)
    return {
        "vertical_datum": opts.datum_label, "epsg": pr.frame.epsg, "resolution_m": 2.0,
        "max_distance_m": max_d, "sounder_accuracy": [a, b],
        "soundings": pr.corrected.n, "rejected": len(pr.rejections),
        # By kind: the QC filter's spikes, and soundings the log lacks a correction's input for.
        "rejected_by_reason": dict(collections.Counter(r.reason.split(":")[0] for r in pr.rejections)),
        "lineage": prod.lineage,
        "warnings": list(pr.warnings), "nodes": int(est.sum()), "support_m": prod.support_m,
        "nodes_interpolated": int(np.isfinite(prod.interpolated_m).sum()) if prod.interpolated_m is not None else None,
        "elevation_min_m": round(float(np.nanmin(prod.elevation_m)), 3) if est.any() else None,
        "elevation_max_m": round(float(np.nanmax(prod.elevation_m)), 3) if est.any() else None,
        "tvu95_median_m": round(float(np.nanmedian(prod.tvu95_m)), 4) if est.any() else None,
        "crosslines": stats, "s44": {k: v for k, v in prod.s44.items() if k not in ("table", "statement")},
        "single_beam_statement": prod.s44["statement"], "truth": truth,
        "geotiff": str(tif), "bag": str(bag), "picture": str(pic), "report": str(html),
        "command": f"riverine survey report {' '.join(names)} {gauge_args} "
                   f"--sounder-accuracy {a:g},{b:g} -o report.html",
        "seconds": round(time.perf_counter() - t0, 2),
    }
