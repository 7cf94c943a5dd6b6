"""The corrections' command-line options, shared by ``survey map|qc|report|ingest``.

Standard-library imports only at module level (``onboard/cli/main.py`` builds every parser
at start-up).
"""

from __future__ import annotations

import argparse
from typing import Any

from missions.survey.errors import SurveyInputError


def datum_options(p: argparse.ArgumentParser) -> None:
    """The corrections' options (docs/survey.md, "Corrections"): a vertical reference, sound speed, squat."""
    g = p.add_argument_group("datum and corrections (bed elevation on a vertical datum)")
    g.add_argument("--gauge", action="append", default=[], metavar="FILE.csv",
                   help="water-level gauge CSV (repeatable: two or more give the slope along the river)")
    g.add_argument("--gnss-heights", action="store_true",
                   help="vertical reference from the antenna's GNSS ellipsoid heights (/gnss/raw)")
    g.add_argument("--separation", type=float, metavar="M", help="datum height = ellipsoid height - M (GNSS mode)")
    g.add_argument("--separation-grid", metavar="FILE", help="separation grid, GTX or GeoTIFF in WGS84 (GNSS mode)")
    g.add_argument("--datum-name", default="", metavar="NAME", help="name of the vertical datum for the products")
    g.add_argument("--sound-speed", type=float, metavar="M/S",
                   help="a measured sound speed (default: from the logged water temperature)")
    g.add_argument("--settlement", metavar="V:S[,V:S...]",
                   help="settlement/squat table: speed m/s : settlement m (water-level mode)")
    g.add_argument("--sounder-accuracy", metavar="A,B",
                   help="the sounder's 1σ accuracy: A m + B × depth (default 0.05,0.002)")
    g.add_argument("--support-distance", type=float, default=None, metavar="M",
                   help="with a datum: a node is in the product (GeoTIFF, BAG, S-44) when a sounding lies "
                   "within M of it (default: the resolution); farther nodes are interpolation, drawn "
                   "faded in the picture only")
    g.add_argument("--no-correction", action="append", default=[],
                   choices=("lever_arm", "sound_speed", "draft", "vertical"),
                   help="switch one correction off (to see what it does; repeatable)")


def datum_from_args(args: argparse.Namespace) -> Any:
    """``DatumOptions`` from the command line, or None when no datum option was given."""
    from dataclasses import replace

    from missions.survey.corrections import CorrectionSwitches
    from missions.survey.process import DatumOptions
    from missions.survey.tpu import TpuParams

    if args.gauge and args.gnss_heights:
        raise SurveyInputError("--gauge and --gnss-heights: choose one vertical reference")
    if (args.separation is not None or args.separation_grid) and not args.gnss_heights:
        raise SurveyInputError("--separation/--separation-grid: only with --gnss-heights")
    if not args.gauge and not args.gnss_heights:
        return None
    table = None
    if args.settlement:
        try:
            table = tuple(
                (float(a), float(b)) for a, b in (pair.split(":") for pair in args.settlement.split(","))
            )
        except ValueError as err:
            raise SurveyInputError(f"--settlement: expected V:S[,V:S...] (m/s : m), got {args.settlement!r}") from err
    off = set(args.no_correction)
    tpu = TpuParams()
    if args.sounder_accuracy:
        try:
            a, b = (float(v) for v in args.sounder_accuracy.split(","))
        except ValueError as err:
            raise SurveyInputError(f"--sounder-accuracy: expected A,B (m, fraction of depth), got "
                                   f"{args.sounder_accuracy!r}") from err
        if not (0 <= a < 1 and 0 <= b < 0.1):
            raise SurveyInputError(f"--sounder-accuracy: {args.sounder_accuracy}: expected 0 <= A < 1 m, 0 <= B < 0.1")
        tpu = replace(tpu, sounder_a_m=a, sounder_b=b)
    return DatumOptions(
        tpu=tpu,
        vertical="gnss" if args.gnss_heights else "water_level",
        gauges=tuple(args.gauge), separation_m=args.separation, separation_grid=args.separation_grid,
        datum_name=args.datum_name, sound_speed_mps=args.sound_speed, settlement_table=table,
        switches=CorrectionSwitches(lever_arm="lever_arm" not in off, sound_speed="sound_speed" not in off,
                                    draft="draft" not in off, vertical="vertical" not in off),
    )


def soundings_csv(pr: Any) -> bytes:
    import numpy as np

    c = pr.corrected
    i = c.inputs
    cols = {
        "time_utc_ns": i.t_ns, "longitude": pr.lon, "latitude": pr.lat, "easting_m": c.x, "northing_m": c.y,
        "antenna_easting_m": i.x_antenna, "antenna_northing_m": i.y_antenna, "raw_range_m": i.raw_range_m,
        "sound_speed_mps": i.sound_speed_mps, "range_m": c.range_m, "roll_deg": i.roll_deg,
        "pitch_deg": i.pitch_deg, "heading_deg": i.heading_deg, "lever_north_m": c.lever_north_m,
        "lever_east_m": c.lever_east_m, "lever_down_m": c.lever_down_m, "speed_mps": i.speed_mps,
        "settlement_m": c.settlement_m, "transducer_depth_m": c.transducer_depth_m,
        "water_surface_m": c.water_surface_m, "depth_below_surface_m": c.depth_below_surface_m,
        "bed_elevation_m": c.bed_elevation_m, "depth_below_datum_m": c.depth_below_datum_m,
        "tvu95_m": pr.tpu.tvu95_m, "thu95_m": pr.tpu.thu95_m,
    }
    if i.antenna_ellipsoid_h_m is not None:
        cols["antenna_ellipsoid_h_m"] = i.antenna_ellipsoid_h_m
        cols["separation_m"] = i.separation_m
    reason = {r.index: r.reason for r in pr.rejections}
    lines = [",".join([*cols, "rejected", "reason"])]
    arr = [np.asarray(v) for v in cols.values()]
    for k in range(c.n):
        vals = [str(int(a[k])) if a.dtype.kind == "i" else f"{float(a[k]):.9g}" for a in arr]
        why = reason.get(k, "")
        lines.append(",".join([*vals, "1" if why else "0", '"' + why.replace('"', "'") + '"' if why else ""]))
    return ("\n".join(lines) + "\n").encode()
