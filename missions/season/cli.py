"""``riverine survey ingest`` and ``survey map|coverage|fill --dataset``: a season's commands.

Registered by ``missions.survey.cli``; standard-library imports only at module level (the
daemon's parser is built from it), and dask and pyarrow only inside the handlers, so
``survey map`` without ``--dataset`` never loads them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from missions.survey.errors import SurveyInputError


def dataset_options(p: argparse.ArgumentParser, kind: str) -> None:
    """``--dataset`` and its selection; for ``map`` also where the tiles are gridded."""
    g = p.add_argument_group("a season's dataset (instead of RUN.mcap logs; `survey ingest` makes one)")
    g.add_argument("--dataset", metavar="DIR", help="the Parquet dataset of soundings")
    g.add_argument("--reach", action="append", default=[], metavar="NAME",
                   help="only this reach (as named at ingest; repeatable)")
    g.add_argument("--since", metavar="DATE", help="only soundings from this UTC date/time on (YYYY-MM-DD)")
    g.add_argument("--until", metavar="DATE", help="only soundings before this UTC date/time")
    if kind != "map":
        return
    g.add_argument("--workers", type=int, metavar="N",
                   help="a local dask cluster of N worker processes (default: one per core)")
    g.add_argument("--scheduler", metavar="tcp://HOST:8786", help="a running dask.distributed scheduler instead")
    g.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for --scheduler to answer (10)")
    g.add_argument("--tile", type=float, default=500.0, metavar="M", help="tile side (500 m)")
    g.add_argument("--halo", type=float, default=100.0, metavar="M",
                   help="soundings read around each tile to start with (100 m; widened where the "
                   "neighbour search needs more)")


def register_ingest(sub: Any, datum_options: Any) -> None:
    i = sub.add_parser("ingest", help="add runs to a season's Parquet dataset (once each)",
                       description="Append the runs' soundings (corrected with a datum option) to a "
                       "Parquet dataset, partitioned by reach, tile and date; a run already there is "
                       "skipped (it is recognised by its content).")
    i.add_argument("logs", nargs="+", metavar="RUN.mcap", help="MCAP logs, one run each")
    i.add_argument("--into", required=True, metavar="DATASET", help="the dataset directory (made if new)")
    i.add_argument("--reach", default="main", metavar="NAME", help="the reach these runs surveyed (main)")
    i.add_argument("--boat", metavar="NAME", help="the boat (default: the log's metadata, else 'unnamed')")
    i.add_argument("--json", action="store_true", help="print the results as JSON")
    datum_options(i)
    i.set_defaults(func=_ingest)


def _need_extra(*modules: str) -> None:
    """The office extra is installed (``pip install 'riverine[season]'``), or say so (exit 2)."""
    import importlib.util

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise SurveyInputError(f"survey ingest/--dataset needs {', '.join(missing)}: "
                               "pip install 'riverine[season]'")


def _emit(args: argparse.Namespace, result: dict[str, Any], lines: list[str]) -> None:
    print(json.dumps(result, indent=2, allow_nan=False) if args.json else "\n".join(lines))


def _ingest(args: argparse.Namespace) -> int:
    from missions.season.dataset import check_dataset_path, ingest, load_catalogue
    from missions.season.runs import read_run
    from missions.survey.cli_datum import datum_from_args
    from missions.survey.progress import Progress

    _need_extra("pyarrow")
    root = Path(args.into)
    check_dataset_path(root, must_exist=False)
    opts = datum_from_args(args)
    cat = load_catalogue(root) if root.is_dir() else None
    epsg = int(str(cat["crs"]).removeprefix("EPSG:")) if cat and cat.get("crs") else None
    t0 = time.perf_counter()
    with Progress("survey ingest") as bar:
        bar.stage("reading and correcting the logs", 0.0, 0.8)
        runs = []
        for n, path in enumerate(args.logs):
            run = read_run(Path(path), boat=args.boat, opts=opts, epsg=epsg)
            epsg = epsg or run.soundings.epsg
            runs.append(run)
            bar(n + 1, len(args.logs))
        bar.stage("writing partitions", 0.8, 1.0)
        written, skipped = ingest(root, runs, args.reach)
    secs = time.perf_counter() - t0
    rows = sum(r["soundings"] for r in written)
    result = {"dataset": str(root), "written": written, "already_stored": [
        {"log": str(r.path), "run_id": r.run_id} for r in skipped], "soundings_written": rows,
        "seconds": round(secs, 2)}
    lines = [f"{r['log']}: run {r['run_id']}, boat {r['boat']}, {r['soundings']} soundings in "
             f"{len(r['partitions'])} partition(s), {r['t_start_utc']} .. {r['t_end_utc']}" for r in written]
    lines += [f"{r.path}: already in the dataset (run {r.run_id}); stored once" for r in skipped]
    lines.append(f"{root}: {len(written)} run(s) added, {len(skipped)} already there ({rows} soundings, "
                 f"{secs:.1f} s)")
    _emit(args, result, lines)
    return 0


def map_dataset(args: argparse.Namespace) -> int:
    """``survey map --dataset``: the tiles on dask, one GeoTIFF (depth_m, sigma_m) and its PNG."""
    import numpy as np

    from drivers.shared.fileio import check_distinct, write_all
    from missions.season.dataset import select
    from missions.season.tiles import connect, grid_season
    from missions.survey import raster, render
    from missions.survey.cli_datum import datum_from_args
    from missions.survey.progress import Progress

    for opt, value in (("--bag", args.bag), ("--soundings-csv", args.soundings_csv), ("--xyz", args.xyz),
                       ("--csv", args.csv), ("--plan", args.plan), ("--support-distance", args.support_distance)):
        if value is not None:
            raise SurveyInputError(f"{opt}: not with --dataset (the dataset map writes the GeoTIFF and its PNG)")
    _need_extra("pyarrow", "distributed")
    if datum_from_args(args) is not None:
        raise SurveyInputError("--gauge/--gnss-heights: with --dataset the corrections are applied at "
                               "`survey ingest` (give them there)")
    if args.workers is not None and args.scheduler:
        raise SurveyInputError("--workers and --scheduler: choose one")
    if not (0 < args.connect_timeout <= 600):
        raise SurveyInputError(f"--connect-timeout: expected 0 < S <= 600 seconds, got {args.connect_timeout}")
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise SurveyInputError(f"--workers: expected 1..256, got {args.workers}")
    out = Path(args.output)
    png = Path(args.png) if args.png else out.with_suffix(".png")
    if not 4 <= args.neighbours <= 64:
        raise SurveyInputError(f"--neighbours: expected 4..64, got {args.neighbours}")
    check_distinct([("--dataset", Path(args.dataset))], [("-o", out), ("--png", png)])
    maxd = 20.0 if args.max_distance is None else float(args.max_distance)
    root = Path(args.dataset).absolute()  # the workers open it: the same path on a shared disk
    sel = select(root, reach=args.reach, since=args.since, until=args.until)
    t0 = time.perf_counter()
    bar = args.progress_bar = Progress("survey map")
    bar.stage("starting the dask cluster" if not args.scheduler else f"connecting to {args.scheduler}", 0.0, 0.05)
    client, cluster = connect(workers=args.workers, scheduler=args.scheduler, timeout_s=args.connect_timeout)
    try:
        nworkers = len(client.scheduler_info().get("workers", {}))
        bar.stage(f"gridding tiles on {nworkers} worker(s)", 0.05, 0.95)
        g = grid_season(sel, client, resolution_m=args.resolution, k=args.neighbours, max_distance_m=maxd,
                        tile_m=args.tile, halo_m=args.halo, progress=bar)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    t_grid = time.perf_counter() - t0
    bar.stage("writing", 0.95, 1.0)
    write_all([(out, raster.geotiff_bands_bytes(g.spec, g.epsg, _crs_name(g.epsg),
                                                 [("depth_m", g.depth_m), ("sigma_m", g.sigma_m)])),
                (png, render.depth_png(_picture(g), f"{root.name} ({sel.rows} soundings)"))])
    bar.close()
    est = np.isfinite(g.depth_m)
    result = {
        "geotiff": str(out), "png": str(png), "dataset": str(root), "crs": f"EPSG:{g.epsg}",
        "resolution_m": g.spec.resolution_m, "width": g.spec.nx, "height": g.spec.ny,
        "nodes_estimated": int(est.sum()), "soundings": sel.rows, "runs": len(sel.run_order),
        "tiles": g.tiles, "workers": nworkers, "halo_max_m": g.halo_max_m,
        "variogram": g.model.variogram.to_dict(), "sigma_scale": g.model.sigma_scale,
        "model_sample": g.model.n_sample,
        "depth_min_m": float(np.nanmin(g.depth_m)) if est.any() else None,
        "depth_max_m": float(np.nanmax(g.depth_m)) if est.any() else None,
        "sigma_median_m": float(np.nanmedian(g.sigma_m)) if est.any() else None,
        "peak_rss_mb_by_worker": {k: round(v / 2**20, 1) for k, v in g.peak_rss_by_worker.items()},
        "cpu_s_by_worker": {k: round(v, 2) for k, v in g.cpu_s_by_worker.items()},
        "model_s": round(g.model_s, 2), "tiles_s": round(g.tiles_s, 2), "seconds": round(t_grid, 2),
    }
    _emit(args, result, [
        f"{sel.rows} soundings of {len(sel.run_order)} run(s) -> {int(est.sum())} nodes at "
        f"{g.spec.resolution_m:g} m, EPSG:{g.epsg}; {g.tiles} tiles on {nworkers} worker(s) in {t_grid:.1f} s",
        f"wrote {out}, {png}",
    ])
    return 0


def _crs_name(epsg: int) -> str:
    from missions.survey.frame import UtmFrame

    return UtmFrame(epsg).name


def _picture(g: Any) -> Any:
    """A DepthMap for ``render.depth_png``: at most ~2000 nodes a side (a season is large)."""
    import math

    from shapely.geometry import MultiLineString, box

    from missions.survey.depthmap import DepthMap
    from missions.survey.frame import UtmFrame
    from missions.survey.gridding import DepthGrid, GridSpec

    s = g.spec
    step = max(1, math.ceil(max(s.nx, s.ny) / 2000))
    spec = GridSpec(s.x0_m, s.y0_m, s.resolution_m * step, len(range(0, s.nx, step)), len(range(0, s.ny, step)))
    grid = DepthGrid(spec, g.depth_m[::step, ::step], g.sigma_m[::step, ::step], g.model.variogram, 0, 0)
    x1, y1 = s.x0_m + (s.nx - 1) * s.resolution_m, s.y0_m - (s.ny - 1) * s.resolution_m
    import numpy as np

    e = np.zeros(0)
    return DepthMap(grid, UtmFrame(g.epsg), box(s.x0_m, y1, x1, s.y0_m), MultiLineString([]), e, e, e)


def load_dataset(args: argparse.Namespace) -> None:
    """For ``survey coverage|fill --dataset``: the selection's soundings on the plan's water
    (all of them without a plan) as one ``SurveyLog`` in ``args.preloaded``."""
    import numpy as np

    from missions.season.dataset import select
    from missions.survey.frame import UtmFrame
    from missions.survey.logs import SurveyLog
    from missions.survey.plans import read_plan

    _need_extra("pyarrow")
    root = Path(args.dataset)
    sel = select(root, reach=args.reach, since=args.since, until=args.until)
    plan = read_plan(args.plan) if args.plan else None
    box = None
    if plan is not None:
        frame = UtmFrame(sel.epsg)
        minx, miny, maxx, maxy = frame.geometry_to_xy(plan.water_wgs84).bounds
        pad = 50.0
        box = (minx - pad, miny - pad, maxx + pad, maxy + pad)
    from missions.season.dataset import read_box

    d = read_box(sel, box, columns=("lon", "lat", "depth_m", "t_ns"))
    if not len(d["lon"]):
        where = f" on {plan.source}'s water" if plan is not None else ""
        raise SurveyInputError(f"{root}: no sounding{where} in the selection")
    t = np.asarray(d["t_ns"], np.int64)
    run = np.asarray(d["run"], np.int64)
    lon, lat = np.asarray(d["lon"], float), np.asarray(d["lat"], float)
    # The dataset keeps soundings, not the fixes: the track flown is the track sounded (a line
    # flown with the sonar off shows as a gap, not as "sonar off").
    log = SurveyLog(t, lat, lon, np.asarray(d["depth_m"], float), np.ones(len(t), bool), run, t, lat, lon, run,
                    (), (str(root),))
    args.preloaded = (log, plan)
    args.logs = [str(root)]
    print(f"{root}: {len(t)} soundings of {len(sel.run_order)} run(s)", file=sys.stderr)
