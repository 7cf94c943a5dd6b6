"""``riverine plan``, ``riverine metrics`` and ``riverine demo``.

Standard library only at module level (the dispatcher imports every command
module at start-up); numpy, shapely and matplotlib load inside the handlers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

PATTERN_CHOICES = ("lcover", "zcover", "zcover-fixed", "tcover")


def _lonlat(text: str) -> tuple[float, float]:
    try:
        lon, lat = (float(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LON,LAT in degrees, got {text!r}") from err
    if not (-180 <= lon <= 180 and -90 <= lat <= 90):
        raise argparse.ArgumentTypeError(f"({lon}, {lat}) is not a WGS84 LON,LAT")
    return lon, lat


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("plan", help="plan a coverage survey of a river map",
                              description="Plan L-Cover, Z-Cover or T-Cover coverage of a river map "
                              "(GeoJSON water polygon, PNG/TIFF mask + world file, or GeoTIFF).")
    p.add_argument("map", metavar="MAP", help="GeoJSON polygon, PNG/TIFF with .pgw/.wld/.tfw (+ .prj), or GeoTIFF")
    p.add_argument("--pattern", required=True, choices=PATTERN_CHOICES)
    p.add_argument("--spacing", required=True, type=float, metavar="M", help="pass spacing s, metres")
    p.add_argument("-o", "--output", required=True, metavar="FILE.plan", help="plan file to write")
    p.add_argument("--preview", metavar="FILE.png", help="also write a picture of the plan")
    p.add_argument("--export", action="append", default=[], metavar="FILE",
                   help="also export: .waypoints (QGC WPL 110), .geojson (lines; the start and end "
                        "markers in FILE.markers.geojson) or .kml (folders 'lines' and 'markers'); repeatable")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--footprint", type=float, metavar="M", help="swath width for coverage (default: spacing)")
    p.add_argument("--margin", type=float, default=3.0, metavar="M", help="distance kept from banks and islands (default 3)")
    p.add_argument("--start", type=_lonlat, metavar="LON,LAT", help="v_s (default: the map's upstream end, docs/planner.md)")
    p.add_argument("--end", type=_lonlat, metavar="LON,LAT", help="the far end (default: the other end of the reach)")
    p.add_argument("--end-behaviour", choices=("far_end", "return"), default="far_end",
                   help="finish at the far end (default) or come back to v_s")
    p.add_argument("--crs", metavar="EPSG:N", help="CRS of a grid without .prj or GeoTIFF keys")
    p.add_argument("--polarity", choices=("white", "black"), default="white", help="which grid pixels are water")
    p.add_argument("--delta-w", type=float, metavar="M", help="L-Cover: cross-section spacing Δw (default min(s, 10))")
    p.add_argument("--min-cluster", type=float, metavar="M", help="L-Cover: shortest cluster before merging")
    p.add_argument("--rays", type=int, default=7, metavar="D", help="Z-Cover: rays per step d (default 7)")
    p.add_argument("--alpha", type=float, default=5.0, metavar="DEG", help="Z-Cover: angle between rays α (default 5)")
    p.add_argument("--theta0", type=float, default=45.0, metavar="DEG", help="Z-Cover: first ray angle θ0 (default 45)")
    p.add_argument("--delta-eps", type=float, default=0.10, metavar="F", help="Z-Cover: allowed relative area change Δε (default 0.10)")
    p.add_argument("--tolerance", type=float, metavar="M",
                   help="cross-track tolerance for placing waypoints (default min(1, footprint/10))")
    p.add_argument("--turn-radius", type=float, default=5.0, metavar="M",
                   help="the boat's turning radius; survey lines are smoothed over half of it (default 5)")
    p.add_argument("--capacity", type=int, default=724, metavar="N",
                   help="the autopilot's mission capacity, home included: longer plans are split into "
                        "legs ending at line ends (default 724)")
    p.add_argument("--current", metavar="SPEC",
                   help="the river's current, for the time model and pass order: uniform:V (V m/s downstream, "
                        "v_s → far end), profile:V (V in the thalweg, ∝ depth^(2/3) on a parabolic bed), "
                        "profile:V:DEPTH.tif (depth from a survey map) or grid:FILE.tif (east, north m/s); "
                        "docs/planner.md")
    p.add_argument("--boat-speed", type=float, default=2.0, metavar="MPS",
                   help="the boat's speed through the water at survey throttle (default 2)")
    p.add_argument("--wp-speed", type=float, metavar="MPS",
                   help="the autopilot's WP_SPEED over the ground (default: not limiting, the boat at "
                        "--boat-speed through the water)")
    p.add_argument("--fixed-angle", type=float, default=45.0, metavar="DEG", help="fixed-angle baseline's angle (default 45)")
    p.add_argument("--crosslines", type=float, metavar="PCT",
                   help="add check lines across the main lines, PCT %% of their length (for `survey qc`)")
    _fleet_options(p)
    p.set_defaults(func=cmd_plan)

    m = subparsers.add_parser("metrics", help="print a plan file's metrics",
                              description="Recompute a plan's metrics (coverage, return path, turns, segments).")
    m.add_argument("plan", metavar="FILE.plan")
    m.add_argument("--map", metavar="MAP", help="measure against this map (default: the plan's geofence)")
    m.add_argument("--crs", metavar="EPSG:N", help="CRS of a grid map without .prj")
    m.add_argument("--footprint", type=float, metavar="M",
                   help="swath width for coverage (default: the plan's footprint_m; needed for a plan "
                   "without its riverine block)")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.set_defaults(func=cmd_metrics)

    # `riverine demo` is the whole simulated survey (onboard/cli/demo.py, issue 7); planning
    # alone of the bundled river is `riverine plan-demo`.
    d = subparsers.add_parser("plan-demo", help="plan the bundled example river (Roanoke, VA)",
                              description="Plan the bundled Roanoke River reach with L-Cover and write the plan and its picture.")
    d.add_argument("-o", "--outdir", default="riverine-demo", metavar="DIR", help="where to write (default ./riverine-demo)")
    d.add_argument("--json", action="store_true", help="print the metrics as JSON")
    d.set_defaults(func=cmd_demo)


def _fleet_options(p: Any) -> None:
    """Several boats on one reach (missions/planner/split.py)."""
    g = p.add_argument_group("several boats (docs/planner.md, 'Several boats')")
    g.add_argument("--boats", type=int, metavar="N", help="cut the reach into N parts balanced by predicted time, "
                   "one plan per boat (-o out.plan gives out.boat1.plan, ...)")
    g.add_argument("--boat-speeds", metavar="V1,V2,...", help="each boat's speed through the water (m/s); the "
                   "number of boats when --boats is not given")
    g.add_argument("--seam-overlap", type=float, default=20.0, metavar="M",
                   help="how far each part reaches into its neighbours' at a seam, flown across as a crossline (default 20)")
    g.add_argument("--launch", type=_lonlat, action="append", default=[], metavar="LON,LAT",
                   help="a boat's launch point, once per boat in boat order: its part is flown from the end nearer it")


def _fleet(args: argparse.Namespace) -> Any:
    """The fleet of ``--boats``/``--boat-speeds``, or None for one boat."""
    from missions.errors import BadInputError
    from missions.planner.split import Fleet

    if args.boats is None and args.boat_speeds is None:
        if args.launch:
            raise BadInputError("command line", "--launch", "is for several boats: give --boats N or --boat-speeds")
        return None
    speeds: tuple[float, ...]
    if args.boat_speeds is not None:
        try:
            speeds = tuple(float(v) for v in args.boat_speeds.split(","))
        except ValueError:
            raise BadInputError("command line", "--boat-speeds",
                                f"{args.boat_speeds!r}: expected speeds in m/s, comma-separated") from None
        if args.boats is not None and args.boats != len(speeds):
            raise BadInputError("command line", "--boats", f"{args.boats}: --boat-speeds gives {len(speeds)} boats")
    else:
        speeds = (args.boat_speed,) * args.boats
    fleet = Fleet(speeds, args.seam_overlap, tuple(args.launch) or (None,) * len(speeds), args.crosslines)
    fleet.check()
    return fleet


def _params(args: argparse.Namespace) -> Any:
    from missions.planner.base import PlanParams

    return PlanParams(
        spacing_m=args.spacing, footprint_m=args.footprint, margin_m=args.margin,
        end_behaviour=args.end_behaviour, delta_w_m=args.delta_w, min_cluster_m=args.min_cluster,
        z_rays=args.rays, z_alpha_deg=args.alpha, z_theta0_deg=args.theta0,
        z_delta_eps=args.delta_eps, z_fixed_deg=args.fixed_angle,
        simplify_m=args.tolerance, turn_radius_m=args.turn_radius, capacity=args.capacity,
        current=args.current, boat_speed_mps=args.boat_speed, wp_speed_mps=args.wp_speed,
    )


def cmd_plan(args: argparse.Namespace) -> int:
    from drivers.shared.fileio import check_distinct, check_target
    from missions.errors import BadInputError
    from missions.plans.exports import markers_path
    from missions.river.maps import map_files
    from missions.service import plan_outputs

    params = _params(args)
    params.check("command line")
    fleet = _fleet(args)
    if args.current is not None:
        from missions.planner.current import CurrentSpec

        CurrentSpec.parse(args.current)  # before the map loads: a typo is exit 2 at once
    outputs: list[tuple[Path, str]] = [(Path(args.output), "plan")]
    if args.preview:
        outputs.append((Path(args.preview), "preview"))
    outputs.extend((Path(e), "export") for e in args.export)
    # Before anything is read or written: no output may be the map (or its world file,
    # its .prj) nor another output, however the two are named.
    named = [("-o" if what == "plan" else f"--{what}", path) for path, what in outputs]
    named += [("--export (its markers file)", markers_path(path)) for path, what in outputs
              if what == "export" and path.suffix.lower() in (".geojson", ".json")]
    if fleet is not None:
        from missions.plans.fleet import boat_outputs

        every = boat_outputs(outputs, len(fleet.speeds))
        named = [("-o" if what == "plan" else f"--{what}", path) for path, what, _ in every]
        named += [("--export (its markers file)", markers_path(path)) for path, what, _ in every
                  if what == "export" and path.suffix.lower() in (".geojson", ".json")]
        outputs = [(path, what) for path, what, _ in every]
    check_distinct([("MAP", f) for f in map_files(args.map)], named)
    for path, what in outputs:
        if not path.parent.exists() and str(path.parent):
            raise BadInputError(str(path), f"--{'output' if what == 'plan' else what}",
                                f"directory {str(path.parent)!r} does not exist")
        check_target(path)  # before planning, not after: a directory, an unwritable place
    if fleet is not None:
        from missions.plans.fleet import plan_fleet_outputs

        fleet_result = plan_fleet_outputs(Path(args.map), args.pattern, params, fleet, every, crs=args.crs,
                                          polarity=args.polarity, start=args.start, end=args.end)
        _print(fleet_result, args.json)
        return 0
    result = plan_outputs(Path(args.map), args.pattern, params, outputs, crs=args.crs,
                          polarity=args.polarity, start=args.start, end=args.end,
                          crosslines_pct=args.crosslines)
    _print(result, args.json)
    return 0


def cmd_metrics(args: argparse.Namespace) -> int:
    from missions.service import plan_metrics

    if args.footprint is not None and not (math.isfinite(args.footprint) and args.footprint > 0):
        from missions.errors import BadInputError

        raise BadInputError("command line", "--footprint", f"{args.footprint}: must be a positive number")
    result = plan_metrics(Path(args.plan), Path(args.map) if args.map else None, crs=args.crs,
                          footprint_m=args.footprint)
    _print(result, args.json)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from importlib.resources import files

    from missions.planner.base import PlanParams
    from missions.service import plan_outputs

    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    src = Path(str(files("missions") / "data" / "roanoke_river_va.geojson"))
    outputs = [(out / "roanoke.plan", "plan"), (out / "roanoke.png", "preview"),
               (out / "roanoke.waypoints", "export")]
    result = plan_outputs(src, "lcover", PlanParams(spacing_m=10.0), outputs)
    if not args.json:
        print(f"wrote {', '.join(str(p) for p, _ in outputs)}")
    _print(result, args.json)
    return 0


def _print_fleet(result: dict[str, Any]) -> None:
    single = result["single_predicted_time_s"]
    print(f"{result['pattern']} plan for {result['boats']} boats (seam overlap {result['seam_overlap_m']:g} m; "
          f"one boat: {single / 3600:.2f} h)")
    for p in result["parts"]:
        m = p["metrics"]
        print(f"  boat {p['boat']}: {p['plan']}, {p['u0_m']:.0f}-{p['u1_m']:.0f} m along the reach, "
              f"{p['boat_speed_mps']:g} m/s, predicted {p['predicted_time_s'] / 3600:.2f} h, "
              f"{m['path_length_m'] / 1000:.2f} km, {m['waypoints']} waypoints, seam crosslines {p['crosslines']}")
    c = result["coverage"]
    print(f"  times within {result['time_spread_pct']:.1f}% of each other; the fleet takes "
          f"{result['fleet_time_to_single']:.2f} × one boat's time")
    print(f"  the boats cover {c['union_of_single_pct']:.2f}% of what one boat's plan covers "
          f"({c['union_covered_area_pct']:.1f}% of the water)")


def _print(result: dict[str, Any], as_json: bool) -> None:
    if as_json:
        json.dump(result, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return
    for w in result.get("warnings", []):
        print(f"warning: {w}", file=sys.stderr)
    if "parts" in result:  # plan --boats N
        _print_fleet(result)
        return
    m = result["metrics"]
    print(f"{result.get('pattern', '')} plan: {m['waypoints']} waypoints, {m['path_length_m'] / 1000:.2f} km "
          f"(survey {m['survey_length_m'] / 1000:.2f} km, transit {m['transit_length_m'] / 1000:.2f} km)")
    if m.get("bound_length_m"):
        print(f"  path {m['path_to_bound']:.3f} × its pattern's bound ({m['bound_length_m'] / 1000:.2f} km), "
              f"{m['path_to_ideal']:.3f} × the ideal ({m['ideal_length_m'] / 1000:.2f} km, area / footprint)")
    if m.get("predicted_time_s"):
        bound = (f", {m['time_to_bound']:.3f} × its bound ({m['time_bound_s'] / 3600:.2f} h, no turns)"
                 if m.get("time_bound_s") else "")
        print(f"  predicted survey time {m['predicted_time_s'] / 3600:.2f} h{bound}")
        if m.get("time_lower_bound_s"):
            print(f"  {m['time_to_lower_bound']:.3f} × the least time any L-Cover plan could take here "
                  f"({m['time_lower_bound_s'] / 3600:.2f} h: any lanes coverage allows, no turns)")
    print(f"  covered {m['covered_area_pct']:.1f}% of the water, {m['covered_reachable_pct']:.1f}% of the reachable water")
    print(f"  return path {m['return_path_pct']:.1f}% ({m['return_path_m'] / 1000:.2f} km back to v_s)")
    print(f"  turns over 30°: {m['turns_over_30deg']}, total turning {m['total_turning_deg']:.0f}°")
    print(f"  segments: mean {m['segment_length_mean_m']:.1f} m, SD {m['segment_length_sd_m']:.1f} m, "
          f"max {m['segment_length_max_m']:.1f} m")
