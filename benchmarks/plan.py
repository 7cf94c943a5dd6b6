"""Plan every pattern on every shared river and both rasters: wall time, peak RSS, metrics.

Each (map, pattern) runs in its own process, so peak RSS is that plan's own
(map loading included, end to end as ``riverine plan`` does it).

    python benchmarks/plan.py [--rivers DIR] [--spacing 10] [--json] [--only NAME]
                              [--save FILE.json] [--before FILE.json]
                              [--current SPEC --boat-speed MPS [--wp-speed MPS]]

``--current`` plans under that current (issue 23) and prints each plan's predicted time,
the current-blind L-Cover's (``blind``, 0 for other patterns), their ratio, and ``best ×``:
the least ratio any plan on the blind plan's lanes can reach (each station's crossings sent
the best way, its turns and transits as the blind plan's: bounds.lane_assignment_s) and
``aware/blind bound``: a strict lower bound of any L-Cover plan's time at the coverage spacing
(any lane count and places, turns at zero: timebound.lcover_time_lower_s) over the blind plan's.
``plan cpu`` is the planning's CPU seconds (the wall time is inflated on a busy machine).

``--before`` prints the issue-14 measures (path / ideal, waypoints and turning per
km, overlap, plan time) of a saved earlier run beside this one, per river and
pattern; benchmarks/plan_before.json holds the figures of the planner before
smoothing and width-following passes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

PATTERNS = ("lcover", "tcover", "zcover", "zcover-fixed")
ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RIVERS = ROOT.parent.parent / "shared" / "rivers"
if not DEFAULT_RIVERS.exists():
    DEFAULT_RIVERS = Path("/work/shared/rivers")
# The shared rasters carry no start/end; use the polygons' cut ends (upstream first).
RASTER_ENDS = {
    "roanoke_river_va_1m": ((-80.086859, 37.283044), (-79.843314, 37.228552)),
    "neckar_heidelberg_de_2m": ((8.676032, 49.410235), (8.902588, 49.450417)),
}


def _one(map_path: str, pattern: str, spacing: float, queue: Any, current: tuple[str | None, float, float | None]
         = (None, 2.0, None)) -> None:
    sys.path.insert(0, str(ROOT))
    from missions.planner.base import PlanParams
    from missions.planner.pipeline import plan_path
    from missions.plans import metrics
    from missions.river.maps import load_map

    t0 = time.monotonic()
    ends = RASTER_ENDS.get(Path(map_path).stem, (None, None))
    river = load_map(map_path, start=ends[0], end=ends[1])
    t1 = time.monotonic()
    c1 = time.process_time()
    params = PlanParams(spacing_m=spacing, current=current[0], boat_speed_mps=current[1], wp_speed_mps=current[2])
    path = plan_path(river, pattern, params)
    t2 = time.monotonic()
    cpu_plan = time.process_time() - c1
    lower = None  # L-Cover under a current: any L-Cover plan's least time over the blind plan's (in plan cpu)
    if pattern == "lcover" and path.blind_time_s and path.time_lower_bound_s:
        lower = path.time_lower_bound_s / path.blind_time_s
    m = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=params.footprint,
                        margin_m=params.margin_m, start=river.start_local, graph=path.frame.graph,
                            bound_m=path.bound_m)
    if path.time is not None:
        m = metrics.with_times(m, path.time.total_s, path.time_bound_s, path.time_lower_bound_s)
    t3 = time.monotonic()
    # The legality target on the full map: path length outside water minus margin, island crossings.
    import numpy as np
    import shapely
    from shapely.geometry import LineString

    legal = river.water_local.buffer(-params.margin_m + 1e-3)
    outside = LineString(path.pts).difference(legal).length
    islands = [shapely.Polygon(r) for r in river.water_local.interiors]
    crossings = 0
    if islands:
        legs = shapely.linestrings(np.stack([path.pts[:-1], path.pts[1:]], axis=1))
        crossings = int(shapely.STRtree(islands).query(legs, predicate="intersects").shape[1])
    # U-turn widths: a boat with turning radius R needs 2·R across to turn on its planned path.
    widths = metrics.uturn_widths(path.pts, path.roles)
    uturn_min = round(float(widths.min()), 2) if len(widths) else None
    narrow = int((widths < 2.0 * params.turn_radius_m - 1e-6).sum())
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    queue.put({"map": Path(map_path).name, "pattern": pattern, "load_s": round(t1 - t0, 2),
               "plan_s": round(t2 - t1, 2), "metrics_s": round(t3 - t2, 2), "total_s": round(t3 - t0, 2),
               "plan_end_to_end_s": round(t2 - t0, 2),
               "peak_rss_mb": round(rss_mb, 1), "outside_m": round(outside, 3),
               "island_crossings": crossings, "uturns": len(widths), "uturn_min_m": uturn_min,
               "uturns_under_2r": narrow, "blind_time_s": round(path.blind_time_s, 1),
               "time_to_blind": round(path.time.total_s / path.blind_time_s, 4) if path.time and path.blind_time_s else None,
               "best_to_blind": round(path.best_ratio, 4) if path.best_ratio is not None else None,
               "bound_to_blind": round(lower, 4) if lower is not None else None,
               "plan_cpu_s": round(cpu_plan, 2),
               **m.to_json()})


def run(map_path: Path, pattern: str, spacing: float, target: Any = _one, extra: tuple[Any, ...] = (),
        kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """``target(map, pattern, spacing, *extra, queue, **kwargs)`` in a fresh process: its row."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(str(map_path), pattern, spacing, *extra, q), kwargs=kwargs or {})
    p.start()
    result: dict[str, Any] = q.get() if p.is_alive() or not q.empty() else {}
    p.join()
    if p.exitcode != 0 or not result:
        return {"map": map_path.name, "pattern": pattern, "error": f"exit {p.exitcode}"}
    return result


HEADER = (f"{'map':34} {'pattern':12} {'load s':>6} {'plan s':>6} {'total s':>7} {'RSS MB':>7} "
          f"{'cov %':>6} {'reach %':>7} {'ret %':>6} {'km':>7} {'transit':>7} {'turns':>6} {'seg SD':>7} "
          f"{'out m':>6} {'isl':>4} {'/ideal':>6} {'/bound':>6} {'wp/km':>6} {'deg/km':>7} {'line°':>6} {'ovl %':>6} {'wps':>6}")


def _row(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"{r['map']:34} {r['pattern']:12} ERROR {r['error']}"
    return (f"{r['map']:34} {r['pattern']:12} {r['load_s']:6.2f} {r['plan_s']:6.2f} {r['total_s']:7.2f} "
            f"{r['peak_rss_mb']:7.0f} {r['covered_area_pct']:6.1f} {r['covered_reachable_pct']:7.1f} "
            f"{r['return_path_pct']:6.1f} {r['path_length_m'] / 1000:7.1f} {r['transit_length_m'] / 1000:7.1f} "
            f"{r['turns_over_30deg']:6d} {r['segment_length_sd_m']:7.1f} {r['outside_m']:6.2f} "
            f"{r['island_crossings']:4d} {r.get('path_to_ideal', 0):6.2f} {r.get('path_to_bound', 0):6.3f} "
            f"{r.get('waypoints_per_km', 0):6.1f} "
            f"{r.get('turning_deg_per_km', 0):7.0f} {r.get('line_turning_deg_per_km', 0):6.0f} "
            f"{r.get('overlap_pct', 0):6.1f} {r['waypoints']:6d}")


def _times(r: dict[str, Any]) -> str:
    if "error" in r:
        return ""
    ratio = r.get("time_to_blind")
    best = r.get("best_to_blind")
    low = r.get("bound_to_blind")
    return (f"  time {r['predicted_time_s'] / 3600:6.2f} h  blind {r['blind_time_s'] / 3600:6.2f} h"
            f"  ×{ratio if ratio is not None else float('nan'):.3f}"
            f"  best ×{best if best is not None else float('nan'):.3f}"
            f"  aware/blind bound ×{low if low is not None else float('nan'):.3f}  /tbound {r.get('time_to_bound', 0):.3f}"
            f"  /tlower {r.get('time_to_lower_bound', 0):.3f}"
            f"  plan cpu {r.get('plan_cpu_s', 0):.1f} s")


#: The issue's targets: (key, bound, patterns it applies to, "max"/"min").
TARGETS = (
    ("covered_area_pct", 99.0, ("lcover", "tcover"), "min"),
    ("path_to_ideal", 1.15, ("lcover", "tcover"), "max"),
    ("path_to_bound", 1.10, ("lcover", "tcover"), "max"),  # issue 23: within 1.10 × the pattern's own bound
    ("waypoints_per_km", 15.0, ("lcover",), "max"),
    ("turning_deg_per_km", 300.0, ("lcover",), "max"),
    ("waypoints_per_km", 20.0, ("tcover",), "max"),
    ("outside_m", 0.0, PATTERNS, "max"),
    ("plan_end_to_end_s", 10.0, PATTERNS, "max"),
)
COMPARE = ("covered_area_pct", "path_to_ideal", "path_to_bound", "waypoints_per_km", "turning_deg_per_km",
           "line_turning_deg_per_km", "overlap_pct", "waypoints", "plan_end_to_end_s")


def _compare(before: list[dict[str, Any]], after: list[dict[str, Any]]) -> str:
    """Markdown table: before → after per (map, pattern), targets missed marked with !."""
    old = {(r["map"], r["pattern"]): r for r in before}
    head = "| map | pattern | " + " | ".join(COMPARE) + " |"
    out = [head, "|" + "---|" * (len(COMPARE) + 2)]
    for r in after:
        if "error" in r:
            continue
        b = old.get((r["map"], r["pattern"]), {})
        cells = []
        for key in COMPARE:
            if key not in r:
                cells.append("")
                continue
            miss = any(k == key and r["pattern"] in pats and (r[key] < bound if how == "min" else r[key] > bound)
                       for k, bound, pats, how in TARGETS)
            was = f"{b[key]:.4g} → " if key in b else ""
            cells.append(f"{was}{r[key]:.4g}{' !' if miss else ''}")
        out.append(f"| {r['map'].split('.')[0]} | {r['pattern']} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def select_maps(rivers: Path, *, raster: bool, only: str | None) -> list[Path]:
    """The shared rivers' polygons (and their rasters), those whose names hold ``only``."""
    maps = sorted(p for p in rivers.glob("*.geojson") if "centerline" not in p.name)
    if raster:
        maps += sorted((rivers / "raster").glob("*.png"))
    return [m for m in maps if not only or only in m.name]


def main() -> int:
    ap = argparse.ArgumentParser(description="Plan every pattern on every shared river and raster.")
    ap.add_argument("--rivers", type=Path, default=DEFAULT_RIVERS)
    ap.add_argument("--spacing", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--only", help="substring of the map file names to run")
    ap.add_argument("--patterns", default=",".join(PATTERNS))
    ap.add_argument("--save", type=Path, help="write the rows as JSON here")
    ap.add_argument("--before", type=Path, help="a saved run to print beside this one")
    ap.add_argument("--no-raster", action="store_true", help="the polygons only")
    ap.add_argument("--current", help="plan under this current (riverine plan --current): prints the predicted "
                    "time, the current-blind plan's and their ratio")
    ap.add_argument("--boat-speed", type=float, default=2.0)
    ap.add_argument("--wp-speed", type=float)
    args = ap.parse_args()
    maps = select_maps(args.rivers, raster=not args.no_raster, only=args.only)
    rows = []
    if not args.json:
        print(HEADER, flush=True)
    for map_path in maps:
        for pat in args.patterns.split(","):
            r = run(map_path, pat, args.spacing, kwargs={"current": (args.current, args.boat_speed, args.wp_speed)})
            rows.append(r)
            if not args.json:
                print(_row(r) + (_times(r) if args.current else ""), flush=True)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    if args.save:
        args.save.write_text(json.dumps(rows, indent=1) + "\n")
    if args.before and not args.json:
        print()
        print(_compare(json.loads(args.before.read_text()), rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
