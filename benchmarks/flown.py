"""Predicted survey time against flown time on our simulator, on a crop of each shared river.

    python benchmarks/flown.py [--rivers DIR] [--only NAME] [--patterns lcover,tcover]
                               [--spacing 20] [--current 1.0] [--boat-speed 2.5] [--wp-speed 4]
                               [--legs N] [--json]

Each river's crop (tests/rivercrops.py: a ~2 km square window of the shared river, planned
from its upstream end) is planned under ``profile:V`` (the simulator's ``--current V`` is the
same rule, docs/planner.md) and the whole plan (or its first ``--legs`` legs) flown by the
simulator in-process on a hand-driven clock (tests/test_planner_current_sim.py's ``fly`` with
tests/support/inproc.py: its physics, autopilot
and mission protocol over MAVLink, no sockets, no wall time): simulated seconds from AUTO to
"Mission Complete" beside the time model's prediction (missions/planner/timing.py). The
issue's target (23): within 5 % on all five rivers at 1.0 m/s.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

RIVERS = ("neckar_heidelberg_de", "rhine_ketsch_mannheim_de", "roanoke_river_va", "thames_london_uk",
          "vistula_warsaw_pl")


def one(river: str, pattern: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    from rivercrops import write_crop
    from test_planner_current_sim import fly

    from missions.planner.base import PlanParams
    from missions.planner.pipeline import plan_path
    from missions.planner.timing import predict
    from missions.river.maps import load_map

    map_path = write_crop(river, tmp / f"{river}.geojson")
    rmap = load_map(map_path)
    params = PlanParams(spacing_m=args.spacing, current=f"profile:{args.current:g}", boat_speed_mps=args.boat_speed,
                        wp_speed_mps=args.wp_speed)
    path = plan_path(rmap, pattern, params)
    pts = path.pts if args.legs is None else path.pts[: args.legs + 1]
    predicted = predict(pts, path.current, path.boat).total_s
    t0 = time.process_time()
    flown = fly(map_path, pts, rmap.projection.to_wgs84, current=args.current, boat=args.boat_speed,
                wp=args.wp_speed, limit_s=200000.0)
    length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
    return {"river": river, "pattern": pattern, "legs": len(pts) - 1, "km": round(length / 1000, 2),
            "predicted_s": round(predicted, 1), "flown_s": round(flown, 1),
            "error_pct": round(100.0 * (predicted - flown) / flown, 2), "cpu_s": round(time.process_time() - t0, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description="Predicted survey time against flown time on our simulator.")
    ap.add_argument("--only", help="substring of the river names to run")
    ap.add_argument("--patterns", default="lcover,tcover")
    ap.add_argument("--spacing", type=float, default=20.0)
    ap.add_argument("--current", type=float, default=1.0, help="the thalweg's speed (m/s): profile:V and --current V")
    ap.add_argument("--boat-speed", type=float, default=2.5)
    ap.add_argument("--wp-speed", type=float, default=4.0)
    ap.add_argument("--legs", type=int, help="fly only the plan's first N legs")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    if not args.json:
        print(f"{'river':26} {'pattern':8} {'legs':>5} {'km':>6} {'predicted s':>11} {'flown s':>8} {'error %':>8} "
              f"{'cpu s':>6}", flush=True)
    with tempfile.TemporaryDirectory() as d:
        for river in RIVERS:
            if args.only and args.only not in river:
                continue
            for pattern in args.patterns.split(","):
                r = one(river, pattern, args, Path(d))
                rows.append(r)
                if not args.json:
                    print(f"{r['river']:26} {r['pattern']:8} {r['legs']:5d} {r['km']:6.1f} {r['predicted_s']:11.0f} "
                          f"{r['flown_s']:8.0f} {r['error_pct']:+8.2f} {r['cpu_s']:6.1f}", flush=True)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    worst = max((abs(r["error_pct"]) for r in rows), default=0.0)
    if not args.json:
        print(f"worst |error| {worst:.2f} % (target: within 5 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
