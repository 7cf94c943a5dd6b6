"""Several boats on one reach (issue 24): split every shared river for N = 2 and 3 boats
and print the acceptance figures.

    python benchmarks/fleet.py [--rivers DIR] [--spacing 10] [--pattern lcover]
                               [--overlap 20] [--boats 2,3] [--only NAME] [--json]

Per river and N: the parts' predicted times and their spread ((slowest − fastest) /
fastest; target ≤ 10 %), the fleet's time over one boat's, how much of the single-boat
plan's covered water the boats' union covers (target ≥ 99 %), and the longest path and
largest fence area any boat has in another's part beyond the seam overlap (target 0).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rivers", default=str(Path(__file__).resolve().parents[2] / "shared" / "rivers"))
    ap.add_argument("--spacing", type=float, default=10.0)
    ap.add_argument("--pattern", default="lcover")
    ap.add_argument("--overlap", type=float, default=20.0)
    ap.add_argument("--boats", default="2,3")
    ap.add_argument("--only")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from missions.planner.base import PlanParams
    from missions.planner.pipeline import plan_path
    from missions.planner.split import Fleet, plan_fleet
    from missions.plans.fleet import coverage_figures, intrusion_figures
    from missions.river.maps import load_map

    rows: list[dict[str, Any]] = []
    params = PlanParams(spacing_m=args.spacing)
    for f in sorted(Path(args.rivers).glob("*.geojson")):
        if "centerline" in f.name or (args.only and args.only not in f.name):
            continue
        river = load_map(f)
        t0 = time.monotonic()
        single = plan_path(river, args.pattern, params)
        t_single = time.monotonic() - t0
        for n in (int(v) for v in args.boats.split(",")):
            t0 = time.monotonic()
            fp = plan_fleet(river, args.pattern, params, Fleet((params.boat_speed_mps,) * n, args.overlap),
                            single=single)
            cov = coverage_figures(fp, params.footprint)
            intr = intrusion_figures(fp)
            assert single.time is not None
            row = {"river": f.stem, "boats": n, "times_h": [round(p.time_s / 3600, 3) for p in fp.parts],
                   "single_h": round(single.time.total_s / 3600, 3), "spread_pct": round(100 * fp.spread, 2),
                   "fleet_to_single": round(max(p.time_s for p in fp.parts) / single.time.total_s, 3),
                   "union_of_single_pct": round(cov["union_of_single_pct"], 2),
                   "path_beyond_m": round(max(i["path_beyond_m"] for i in intr), 2),
                   "fence_beyond_m2": round(max(i["fence_beyond_m2"] for i in intr), 2),
                   "rounds": fp.rounds, "plan_s": round(time.monotonic() - t0 + t_single, 1)}
            rows.append(row)
            if not args.json:
                print(f"{row['river']:28s} N={n}  parts {', '.join(f'{t:.2f}' for t in row['times_h'])} h "
                      f"(one boat {row['single_h']:.2f} h)  spread {row['spread_pct']:5.2f} %  "
                      f"fleet/one {row['fleet_to_single']:.3f}  union {row['union_of_single_pct']:6.2f} % of one's  "
                      f"beyond overlap: path {row['path_beyond_m']:.1f} m, fence {row['fence_beyond_m2']:.1f} m²  "
                      f"({row['rounds']} rounds, {row['plan_s']:.0f} s)", flush=True)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
