"""``riverine survey map|coverage|fill``: the crew's questions at the end of the day.

Registered by ``onboard/cli/main.py``; standard-library imports only at module level
(numpy, scipy, shapely and matplotlib load inside the handlers).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from missions.survey.cli_datum import datum_from_args as _datum
from missions.survey.cli_datum import datum_options, soundings_csv
from missions.survey.errors import SurveyInputError

if TYPE_CHECKING:
    from missions.survey.logs import SurveyLog
    from missions.survey.plans import SurveyPlan


def register(subparsers: Any) -> None:
    survey = subparsers.add_parser(
        "survey",
        help="after the run: depth map, coverage achieved, plan for the gaps",
        description="Post-survey products from the recorder's MCAP logs.",
    )
    sub = survey.add_subparsers(dest="survey_command", metavar="SUBCOMMAND")
    survey.set_defaults(func=lambda _args: _usage(survey))

    from missions.season import cli as season_cli

    def logs_and_plan(p: argparse.ArgumentParser, plan_required: bool = False, dataset: str = "") -> None:
        p.add_argument("logs", nargs="*" if dataset else "+", metavar="RUN.mcap", help="MCAP logs of one survey")
        if dataset:
            season_cli.dataset_options(p, dataset)
        p.add_argument(
            "--plan", metavar="FILE.plan", required=plan_required,
            help="the plan flown (default: the plan attached to the first log)"
            if not plan_required else "the plan flown",
        )
        p.add_argument("--json", action="store_true", help="print the results as JSON")

    m = sub.add_parser("map", help="bathymetric grid with uncertainty: GeoTIFF, PNG, XYZ, CSV")
    logs_and_plan(m, dataset="map")
    m.add_argument("-o", "--output", required=True, metavar="depth.tif", help="GeoTIFF (bands: depth_m, sigma_m)")
    m.add_argument("--png", metavar="depth.png", help="picture (default: beside the GeoTIFF)")
    m.add_argument(
        "--xyz", metavar="depth.xyz",
        help="gridded XYZ (easting northing depth, GDAL's XYZ raster) with its CRS in "
        "FILE.aux.xml (default: beside the GeoTIFF)",
    )
    m.add_argument(
        "--csv", metavar="depth.csv",
        help="CSV of the nodes, header first, with the easting/northing CRS in a .prj "
        "beside it (default: beside the GeoTIFF)",
    )
    m.add_argument("--resolution", type=float, default=2.0, metavar="M", help="grid cell size in metres (2)")
    m.add_argument("--neighbours", type=int, default=32, metavar="K", help="soundings bins per kriged node (32)")
    m.add_argument(
        "--max-distance", type=float, default=None, metavar="M",
        help="leave nodes farther than this from any sounding empty (20 m; with a datum: half the plan's "
        "line spacing, else 5 m — a hydrographic product does not extrapolate past its lines)",
    )
    datum_options(m)
    m.add_argument("--bag", metavar="OUT.bag", help="also write a BAG 1.6 (elevation, uncertainty; needs a datum option)")
    m.add_argument("--soundings-csv", metavar="FILE.csv",
                   help="every corrected sounding with all its inputs (needs a datum option)")
    m.set_defaults(func=_with_progress(_logs_or_dataset(_map)))
    season_cli.register_ingest(sub, datum_options)

    q = sub.add_parser("qc", help="crossline differences at crossings and spikes rejected along track")
    logs_and_plan(q)
    datum_options(q)
    q.add_argument("--order", choices=("Exclusive", "Special", "1a", "1b", "2"), default="Special",
                   help="S-44 order whose TVU the crossing differences are held to (Special)")
    q.add_argument("--rejected-csv", metavar="FILE.csv", help="write the rejected soundings with their reasons")
    q.set_defaults(func=_with_progress(_qc))

    r = sub.add_parser("report", help="one self-contained HTML report: maps, S-44, crosslines, corrections")
    logs_and_plan(r)
    datum_options(r)
    r.add_argument("-o", "--output", required=True, metavar="report.html", help="the HTML file to write")
    r.add_argument("--order", choices=("Exclusive", "Special", "1a", "1b", "2"), default="Special",
                   help="S-44 order for the crossline check (Special)")
    r.add_argument("--resolution", type=float, default=2.0, metavar="M", help="grid cell size in metres (2)")
    r.add_argument("--max-distance", type=float, default=None, metavar="M",
                   help="leave nodes farther than this from any sounding empty (half the plan's line spacing, "
                   "else 5 m)")
    r.set_defaults(func=_with_progress(_report))

    c = sub.add_parser("coverage", help="area sounded against the plan, gaps, lines flown with the sonar off")
    logs_and_plan(c, dataset="coverage")
    c.add_argument("--footprint", type=float, metavar="M", help="swath width (default: the plan's footprint_m)")
    c.add_argument("--png", metavar="coverage.png", help="write an overlay picture")
    c.set_defaults(func=_logs_or_dataset(_coverage))

    f = sub.add_parser("fill", help="a plan that covers only what was missed")
    logs_and_plan(f, plan_required=True, dataset="fill")
    f.add_argument("-o", "--output", required=True, metavar="gaps.plan", help="the gap plan to write")
    f.add_argument(
        "--start", metavar="LON,LAT",
        help="where the boat sets off (default: the plan's start_lonlat)",
    )
    f.add_argument("--return", dest="return_to_start", action="store_true", help="end back at the start")
    f.add_argument("--footprint", type=float, metavar="M", help="swath width (default: the plan's footprint_m)")
    f.add_argument("--png", metavar="gaps.png", help="write an overlay of the gaps and the gap route")
    f.set_defaults(func=_logs_or_dataset(_fill))


def _processed(args: argparse.Namespace, opts: Any, bar: Any = None) -> tuple[Any, Any, Any]:
    from missions.survey.boats import process_boats

    if bar is not None:
        bar.stage("reading the logs", 0.0, 0.1)
    log, plan = _load(args)
    if bar is not None:
        bar.stage("corrections, TPU, spike filter", 0.1, 0.25)
    pr = process_boats(args.logs, log, plan, opts)  # several boats' logs: each boat's on its own
    if bar is not None and pr.warnings:
        bar.close()
    for w in pr.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return log, plan, pr


def _progress(args: argparse.Namespace) -> Any:
    """The command's progress bar on stderr (drawn on a terminal only)."""
    from missions.survey.progress import Progress

    bar = Progress(f"survey {args.survey_command}")
    args.progress_bar = bar
    return bar


def _logs_or_dataset(fn: Any) -> Any:
    """The command on its logs, or on a season's dataset (``--dataset``: ``missions.season.cli``)."""
    def run(args: argparse.Namespace) -> int:
        if getattr(args, "dataset", None) is not None:
            from missions.season import cli as season_cli

            if args.logs:
                raise SurveyInputError(f"survey {args.survey_command}: give RUN.mcap logs or --dataset, not both")
            if args.survey_command == "map":
                return season_cli.map_dataset(args)
            season_cli.load_dataset(args)  # the dataset's soundings as one log: coverage, fill
        elif not args.logs:
            raise SurveyInputError(f"survey {args.survey_command}: give the RUN.mcap logs, or --dataset DIR")
        return int(fn(args))
    return run


def _with_progress(fn: Any) -> Any:
    """Run a command; its bar's line is cleared however it ends (an error is printed after)."""
    def run(args: argparse.Namespace) -> int:
        try:
            return int(fn(args))
        finally:
            bar = getattr(args, "progress_bar", None)
            if bar is not None:
                bar.close()
    return run


#: Kriging solves a (K+3)-square system per node, 2,048 nodes at a time: K = 64
#: keeps that under ~100 MB per batch, well inside the 2 GB budget on a Pi.
MAX_NEIGHBOURS = 64


def _positive(args: argparse.Namespace, *names: str) -> None:
    """Each named option, if given, is a finite number > 0 (NaN and inf are bad input)."""
    import math

    for name in names:
        value = getattr(args, name, None)
        if value is not None and not (math.isfinite(value) and value > 0):
            flag = "--" + name.replace("_", "-")
            raise SurveyInputError(f"{flag}: expected a finite number > 0 (metres), got {value}")


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return 2


def _check_outputs(args: argparse.Namespace, outputs: list[tuple[str, Path]]) -> None:
    """Before reading anything: no output is a log, the plan, or another output (exit 2)."""
    from drivers.shared.fileio import check_distinct

    inputs = [("RUN.mcap", Path(p)) for p in args.logs]
    if getattr(args, "plan", None):
        inputs.append(("--plan", Path(args.plan)))
    check_distinct(inputs, outputs)


def _write_all(outputs: list[tuple[Path, bytes]]) -> None:
    """All outputs or none (temp file, fsync, rename): ``drivers.shared.fileio``."""
    from drivers.shared.fileio import write_all

    for target, _ in outputs:
        if not target.parent.is_dir():
            raise SurveyInputError(f"{target}: directory {target.parent} does not exist")
    write_all(outputs)


def _load(args: argparse.Namespace) -> tuple[SurveyLog, SurveyPlan | None]:
    from missions.survey.logs import read_logs

    if getattr(args, "preloaded", None) is not None:  # --dataset: read by missions.season.cli
        return args.preloaded  # type: ignore[no-any-return]
    from missions.survey.plans import plan_of_logs, read_plan

    log = read_logs(args.logs)
    for warning in log.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    plan = None
    if args.plan:
        plan = read_plan(args.plan)
    elif log.plans:
        plan = plan_of_logs(log.plans, args.logs)  # several boats' plans of one reach: merged
    for warning in plan.plan.warnings if plan is not None else ():
        print(f"warning: {warning}", file=sys.stderr)
    return log, plan


def _emit(args: argparse.Namespace, result: dict[str, Any], lines: list[str]) -> None:
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
    else:
        print("\n".join(lines))


def _map(args: argparse.Namespace) -> int:
    import numpy as np

    from missions.survey import raster, render
    from missions.survey.depthmap import build_depth_map

    out = Path(args.output)
    png = Path(args.png) if args.png else out.with_suffix(".png")
    xyz = Path(args.xyz) if args.xyz else out.with_suffix(".xyz")
    csv = Path(args.csv) if args.csv else out.with_suffix(".csv")
    _check_outputs(args, [("-o", out), ("--png", png), ("--xyz", xyz),
                          ("--xyz (its .aux.xml)", xyz.with_name(xyz.name + ".aux.xml")),
                          ("--csv", csv), ("--csv (its .prj)", csv.with_suffix(".prj"))])
    if not 4 <= args.neighbours <= MAX_NEIGHBOURS:
        raise SurveyInputError(f"--neighbours: expected 4..{MAX_NEIGHBOURS}, got {args.neighbours}")
    _positive(args, "resolution", "max_distance", "support_distance")
    opts = _datum(args)
    if opts is not None:
        return _map_datum(args, opts, out, png)
    if args.bag or args.soundings_csv:
        raise SurveyInputError("--bag/--soundings-csv: need a vertical datum (--gauge FILE or --gnss-heights)")
    if args.support_distance is not None:
        raise SurveyInputError("--support-distance: needs a vertical datum (--gauge FILE or --gnss-heights)")
    if args.max_distance is None:
        args.max_distance = 20.0
    t0 = time.perf_counter()
    bar = _progress(args)
    bar.stage("reading the logs", 0.0, 0.15)
    log, plan = _load(args)
    t_read = time.perf_counter() - t0
    bar.stage("kriging", 0.15, 0.9)
    dm = build_depth_map(
        log, plan, resolution_m=args.resolution, k=args.neighbours, max_distance_m=args.max_distance,
        progress=bar,
    )
    t_grid = time.perf_counter() - t0 - t_read
    bar.stage("writing", 0.9, 1.0)
    _write_all([
        (out, raster.geotiff_bytes(dm)),
        (xyz, raster.xyz_bytes(dm)),
        (xyz.with_name(xyz.name + ".aux.xml"), raster.xyz_aux_xml_bytes(dm)),
        (csv, raster.csv_bytes(dm)),
        (csv.with_suffix(".prj"), raster.prj_bytes(dm)),
        (png, render.depth_png(dm, Path(args.logs[0]).stem)),
    ])
    bar.close()
    g = dm.grid
    est = np.isfinite(g.depth_m)
    result = {
        "geotiff": str(out), "png": str(png), "xyz": str(xyz), "csv": str(csv),
        "crs": f"EPSG:{dm.frame.epsg}", "resolution_m": g.spec.resolution_m,
        "width": g.spec.nx, "height": g.spec.ny, "nodes_estimated": int(est.sum()),
        "soundings": len(log.sounding_ok), "valid_soundings": g.n_soundings, "bins": g.n_bins,
        "plan": plan.source if plan is not None else None,
        "variogram": g.variogram.to_dict(),
        "depth_min_m": float(np.nanmin(g.depth_m)) if est.any() else None,
        "depth_max_m": float(np.nanmax(g.depth_m)) if est.any() else None,
        "sigma_median_m": float(np.nanmedian(g.sigma_m)) if est.any() else None,
        "read_s": round(t_read, 2), "grid_s": round(t_grid, 2),
        "warnings": list(log.warnings),
    }
    v = g.variogram
    _emit(args, result, [
        f"{g.n_soundings} valid soundings of {len(log.sounding_ok)} ({g.n_bins} bins) -> "
        f"{int(est.sum())} nodes at {g.spec.resolution_m:g} m, EPSG:{dm.frame.epsg}",
        f"variogram: nugget {v.nugget_m2 ** 0.5:.3f} m (sd), sill {v.sill_m2 ** 0.5:.2f} m (sd), "
        f"range {v.range_m:.1f} m (Matern 5/2)",
        f"depth {result['depth_min_m']:.2f}..{result['depth_max_m']:.2f} m, median sigma "
        f"{result['sigma_median_m']:.3f} m" if est.any() else "no node estimated",
        f"wrote {out}, {xyz}, {csv}, {png} (read {t_read:.1f} s, grid {t_grid:.1f} s)",
    ])
    return 0


def _coverage(args: argparse.Namespace) -> int:
    from missions.survey import render
    from missions.survey.coverage import assess_coverage

    _positive(args, "footprint")
    if args.png:
        _check_outputs(args, [("--png", Path(args.png))])
    log, plan = _load(args)
    rep = assess_coverage(log, plan, footprint_m=args.footprint)
    result = rep.to_dict()
    result["plan"] = plan.source if plan is not None else None
    result["warnings"] = list(log.warnings)
    if args.png:
        _write_all([(Path(args.png), render.coverage_png(rep, Path(args.logs[0]).stem))])
        result["png"] = args.png
    lines = [
        f"sounded {rep.achieved_area_m2:.0f} m² = {rep.achieved_pct_of_water:.1f} % of the water "
        f"({rep.n_valid} valid soundings of {rep.n_soundings}, footprint {rep.footprint_m:g} m)",
    ]
    if rep.planned_pct_of_water is not None:
        lines.append(
            f"planned swath {rep.planned_pct_of_water:.1f} % of the water; sounded "
            f"{rep.achieved_pct_of_planned:.1f} % of it"
            + (f" (plan's own metric: {rep.plan_metric_pct:.1f} %)" if rep.plan_metric_pct is not None else "")
        )
    for i, g in enumerate(rep.gaps):
        lines.append(
            f"gap {i + 1}: {g.area_m2:.0f} m² around {g.inside_lonlat[1]:.6f}, {g.inside_lonlat[0]:.6f} "
            f"(lat, lon); lines {', '.join(map(str, g.lines)) or '-'}"
        )
    off = [ln for ln in rep.lines if ln.status == "sonar_off"]
    for ln in off:
        lines.append(f"line {ln.id} flown with the sonar off: flown {ln.flown_pct:.0f} %, sounded {ln.sounded_pct:.0f} %")
    if rep.planned_xy is not None and not rep.gaps:
        lines.append("no gap")
    if args.png:
        lines.append(f"wrote {args.png}")
    _emit(args, result, lines)
    return 0


def _parse_lonlat(text: str) -> tuple[float, float]:
    try:
        lon_s, lat_s = text.split(",")
        lon, lat = float(lon_s), float(lat_s)
    except ValueError as err:
        raise SurveyInputError(f"--start: expected LON,LAT in degrees, got {text!r}") from err
    if not (-180 <= lon <= 180 and -90 <= lat <= 90):
        raise SurveyInputError(f"--start: {text!r} is not a longitude,latitude pair")
    return lon, lat


def _fill(args: argparse.Namespace) -> int:
    import numpy as np
    from shapely.geometry import Point

    from missions.plans import planfile
    from missions.survey import render
    from missions.survey.coverage import assess_coverage
    from missions.survey.fill import NothingToFill, plan_fill, route_metrics
    from missions.survey.planout import fill_plan

    _positive(args, "footprint")
    _check_outputs(args, [("-o", Path(args.output)), *([("--png", Path(args.png))] if args.png else [])])
    log, plan = _load(args)
    assert plan is not None  # --plan is required
    rep = assess_coverage(log, plan, footprint_m=args.footprint)
    if args.start:
        start = _parse_lonlat(args.start)
    else:
        start = plan.start_lonlat
    sx, sy = rep.frame.to_xy(*start)
    if not rep.water_xy.buffer(rep.footprint_m).contains(Point(float(sx), float(sy))):
        raise SurveyInputError(f"--start: {start[0]},{start[1]} is not on the plan's water ({plan.source})")
    try:
        route = plan_fill(rep, plan, start_xy=(float(sx), float(sy)), return_to_start=args.return_to_start)
    except NothingToFill as done:
        # Good news, not a failure: say so, and write no (empty, invalid) plan.
        _emit(args, {"plan": None, "source_plan": plan.source, "lines": [], "message": str(done)}, [str(done)])
        return 0
    metrics = route_metrics(route, rep.water_xy, rep.footprint_m)
    gap_plan = fill_plan(plan, route, rep.frame, metrics, source_logs=[str(p) for p in args.logs],
                         footprint_m=rep.footprint_m)
    outputs = [(Path(args.output), planfile.dumps(gap_plan))]
    if args.png:
        outputs.append((Path(args.png), render.coverage_png(rep, Path(args.logs[0]).stem, route=route)))
    _write_all(outputs)
    result = {
        "plan": str(args.output),
        "source_plan": plan.source,
        "lines": [
            {"id": i, "source_line": s.source_line, "length_m": round(s.length_m, 1)}
            for i, s in enumerate(route.stretches)
        ],
        "items": int(len(route.xy)),
        "survey_length_m": round(route.survey_m, 1),
        "transit_length_m": round(route.transit_m, 1),
        "gap_area_m2": round(sum(g.area_m2 for g in rep.gaps), 1),
        "gap_area_left_m2": round(route.unfilled_gap_m2, 1),
        "start_lonlat": list(start),
        "metrics": metrics,
    }
    lines = [
        f"{len(route.stretches)} stretch(es) to re-fly, {route.survey_m:.0f} m of survey and "
        f"{route.transit_m:.0f} m of transit from {start[1]:.6f}, {start[0]:.6f} (lat, lon)",
        *(
            f"  {i}: from line {s.source_line}, {s.length_m:.0f} m"
            for i, s in enumerate(route.stretches)
        ),
        f"wrote {args.output} ({len(route.xy)} items)",
    ]
    if float(np.round(route.unfilled_gap_m2)) > 0:
        lines.append(f"gap area not on any survey line (left unplanned): {route.unfilled_gap_m2:.0f} m²")
    _emit(args, result, lines)
    return 0


def product_bag_grid(prod: Any, title: str) -> Any:
    """The BAG grid of a datum product (elevation and TVU95, the product's CRS, datum and lineage)."""
    from missions.survey.bag import BagGrid

    pr = prod.processed
    spec = prod.spec
    return BagGrid(prod.elevation_m, prod.tvu95_m, spec.x0_m, spec.y0_m, spec.resolution_m,
                   pr.frame.crs.to_wkt(version="WKT1_GDAL"), pr.options.datum_label, prod.lineage, title)


def _map_datum(args: argparse.Namespace, opts: Any, out: Path, png: Path) -> int:
    import numpy as np

    if args.xyz or args.csv:
        raise SurveyInputError("--xyz/--csv: the depth grids are not written with a datum; the bed elevation "
                               "is in the GeoTIFF and the BAG, every sounding in --soundings-csv")

    from missions.survey import raster
    from missions.survey.bag import bag_bytes
    from missions.survey.process import grid_product
    from missions.survey.report import product_png

    t0 = time.perf_counter()
    bar = _progress(args)
    log, plan, pr = _processed(args, opts, bar)
    bar.stage("kriging the bed", 0.25, 0.9)
    prod = grid_product(pr, plan, resolution_m=args.resolution, k=args.neighbours,
                        max_distance_m=_product_max_distance(args, plan), support_m=args.support_distance,
                        progress=bar)
    bar.stage("writing the products", 0.9, 1.0)
    title = Path(args.logs[0]).stem
    outputs = [
        (out, raster.geotiff_bands_bytes(prod.spec, pr.frame.epsg, pr.frame.name,
                                         [("elevation_m", prod.elevation_m), ("tvu95_m", prod.tvu95_m)])),
        (png, product_png(prod, title)),
    ]
    if args.bag:
        outputs.append((Path(args.bag), bag_bytes(product_bag_grid(prod, title))))
    if args.soundings_csv:
        outputs.append((Path(args.soundings_csv), soundings_csv(pr)))
    _write_all(outputs)
    bar.close()
    est = np.isfinite(prod.elevation_m)
    result = {
        "geotiff": str(out), "png": str(png), "bag": args.bag, "soundings_csv": args.soundings_csv,
        "crs": f"EPSG:{pr.frame.epsg}", "vertical_datum": opts.datum_label, "bands": ["elevation_m", "tvu95_m"],
        "resolution_m": args.resolution, "nodes_estimated": int(est.sum()), "soundings": pr.corrected.n,
        "rejected": len(pr.rejections), "lineage": prod.lineage, "support_m": prod.support_m,
        "nodes_interpolated": int(np.isfinite(prod.interpolated_m).sum()) if prod.interpolated_m is not None else None, "warnings": pr.warnings, "s44": prod.s44,
        "elevation_min_m": float(np.nanmin(prod.elevation_m)) if est.any() else None,
        "elevation_max_m": float(np.nanmax(prod.elevation_m)) if est.any() else None,
        "tvu95_median_m": float(np.nanmedian(prod.tvu95_m)) if est.any() else None,
        "seconds": round(time.perf_counter() - t0, 2),
    }
    _emit(args, result, [
        f"{pr.corrected.n} soundings corrected ({len(pr.rejections)} rejected) -> {int(est.sum())} nodes, "
        f"EPSG:{pr.frame.epsg}, heights on {opts.datum_label}",
        *(f"  {s}" for s in prod.lineage),
        f"S-44: every node meets {prod.s44['order_met_by_all_nodes']}, 95 % meet "
        f"{prod.s44['order_met_by_95pct_of_nodes']} (uncertainty only; single-beam claims at most 1b)",
        f"wrote {', '.join(str(p) for p, _ in outputs)}",
    ])
    return 0


def _product_max_distance(args: argparse.Namespace, plan: Any) -> float:
    """Nodes are kept within half a line spacing of a sounding: beyond the outer lines kriging
    extrapolates towards the banks with a σ that was measured optimistic (docs/survey.md)."""
    if args.max_distance is not None:
        return float(args.max_distance)
    spacing = plan.spacing_m if plan is not None else None
    return float(spacing) / 2.0 if spacing else 5.0


def _need_datum(args: argparse.Namespace) -> Any:
    opts = _datum(args)
    if opts is None:
        raise SurveyInputError(f"survey {args.survey_command}: give a vertical reference (--gauge FILE or --gnss-heights)")
    return opts


def _qc(args: argparse.Namespace) -> int:
    from missions.survey.process import crossline_check

    opts = _need_datum(args)
    bar = _progress(args)
    _, _, pr = _processed(args, opts, bar)
    bar.stage("crossings", 0.25, 1.0)
    cs, stats = crossline_check(pr, args.order)
    bar.close()
    if args.rejected_csv:
        import datetime as dt

        rows = ["index,time_utc,value_m,median_m,reason"] + [
            f"{r.index},{dt.datetime.fromtimestamp(r.t_ns / 1e9, dt.UTC).isoformat(timespec='milliseconds')},"
            f"{r.value_m:.4f},{r.median_m:.4f},\"{r.reason}\"" for r in pr.rejections]
        _write_all([(Path(args.rejected_csv), ("\n".join(rows) + "\n").encode())])
    result = {
        "crossings": stats,
        "crossing_list": [{"x": c.x, "y": c.y, "depth_m": c.depth_m, "difference_m": c.difference_m,
                           "allowed_m": c.allowed_m, "pairs": c.pairs, "within": c.within} for c in cs],
        "soundings": pr.corrected.n,
        "rejected": [{"index": r.index, "t_ns": r.t_ns, "value_m": r.value_m, "reason": r.reason}
                     for r in pr.rejections],
        "warnings": pr.warnings,
    }
    lines = [f"{stats['crossings']} crossing(s)"]
    if cs:
        lines.append(
            f"difference mean {stats['mean_m']:+.3f} m, sigma {stats['sigma_m']:.3f} m, 95 % of |d| <= "
            f"{stats['abs_p95_m']:.3f} m; {stats['within_pct']:.1f} % within the {args.order} TVU"
        )
    lines.append(f"{len(pr.rejections)} of {pr.corrected.n} soundings rejected")
    lines.extend(f"  sounding {r.index}: {r.reason}" for r in pr.rejections[:50])
    if len(pr.rejections) > 50:
        lines.append(f"  ... {len(pr.rejections) - 50} more (--json or --rejected-csv for all)")
    _emit(args, result, lines)
    return 0


def _report(args: argparse.Namespace) -> int:
    from missions.survey.process import crossline_check, grid_product
    from missions.survey.report import html_report, product_png
    from missions.survey.sensors import read_sensors

    _positive(args, "resolution", "max_distance", "support_distance")
    opts = _need_datum(args)
    t0 = time.perf_counter()
    bar = _progress(args)
    log, plan, pr = _processed(args, opts, bar)
    bar.stage("kriging the bed", 0.25, 0.85)
    prod = grid_product(pr, plan, resolution_m=args.resolution, max_distance_m=_product_max_distance(args, plan),
                        support_m=args.support_distance, progress=bar)
    bar.stage("crossings, pictures, report", 0.85, 1.0)
    cs, stats = crossline_check(pr, args.order)
    png = product_png(prod, Path(args.logs[0]).stem, cs)
    setup_raw = read_sensors(args.logs).setup_raw
    body = html_report(prod, crossings=stats, png=png, logs=[str(p) for p in args.logs],
                       config=setup_raw[0] if setup_raw else {},
                       extra={"plan": plan.source if plan is not None else None,
                              "gauges": list(opts.gauges), "separation_grid": opts.separation_grid})
    _write_all([(Path(args.output), body)])
    bar.close()
    result = {"report": args.output, "s44": prod.s44, "crossings": stats, "seconds": round(time.perf_counter() - t0, 2)}
    _emit(args, result, [f"wrote {args.output} ({len(body) // 1024} kB)"])
    return 0
