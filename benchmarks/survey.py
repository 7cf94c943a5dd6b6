"""Benchmark `riverine survey`: time and peak memory at 10k, 100k and 1M soundings.

Wall and CPU time are both printed: the machine is shared, and CPU time (all
threads of the process) is the steadier figure. Each size runs in a fresh subprocess (so peak RSS is that size's alone): a
meandering reach 120 m wide with passes every 10 m, long enough for the boat at
2 m/s and 10 Hz to log N soundings; the log is written as MCAP by the contract
(up to --mcap-max soundings; above that the arrays go straight to the gridder),
then read, gridded at 2 m and assessed for coverage.

    python benchmarks/survey.py [--sizes 10000,100000,1000000] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))


def one(n: int, mcap_max: int) -> dict[str, float | int | str]:
    import numpy as np
    import shapely
    import survey_flight as sf

    from missions.survey.coverage import assess_coverage
    from missions.survey.depthmap import build_depth_map
    from missions.survey.gridding import GridSpec, grid_depth
    from missions.survey.logs import read_logs
    from missions.survey.plans import parse_plan

    width, spacing = 120.0, 10.0
    n_lines = int((width - 10.0) // spacing) + 1
    length = n * 0.2 / n_lines * 0.97
    reach = sf.meander_reach(length_m=max(length, 60.0), width_m=width, amp_m=40.0)
    plan = sf.lines_plan(reach, spacing_m=spacing)
    flight = sf.fly(reach, plan)
    out: dict[str, float | int | str] = {"soundings": int(len(flight.t_ns)), "reach_m": round(length)}
    if n <= mcap_max:
        with tempfile.TemporaryDirectory() as d:
            path = sf.write_mcap(Path(d) / "run.mcap", reach, plan, flight)
            out["mcap_mb"] = round(path.stat().st_size / 1e6, 1)
            t, c = time.perf_counter(), time.process_time()
            log = read_logs([path])
            out["read_s"] = round(time.perf_counter() - t, 2)
            out["read_cpu_s"] = round(time.process_time() - c, 2)
        splan = parse_plan(log.plans[0], "attached")
        t, c = time.perf_counter(), time.process_time()
        dm = build_depth_map(log, splan, resolution_m=2.0)
        out["grid_s"] = round(time.perf_counter() - t, 2)
        out["grid_cpu_s"] = round(time.process_time() - c, 2)
        out["nodes"] = int(np.isfinite(dm.grid.depth_m).sum())
        t = time.perf_counter()
        assess_coverage(log, splan)
        out["coverage_s"] = round(time.perf_counter() - t, 2)
    else:
        # Straight to the gridder in local metres (the MCAP write alone would take minutes).
        x, y, z = flight.x, flight.y, flight.depth_m
        spec = GridSpec.covering(*reach.water_local.bounds, 2.0)
        gx, gy = spec.centres()
        mask = shapely.contains_xy(reach.water_local, gx, gy)
        t, c = time.perf_counter(), time.process_time()
        g = grid_depth(x, y, z, spec, mask)
        out["grid_s"] = round(time.perf_counter() - t, 2)
        out["grid_cpu_s"] = round(time.process_time() - c, 2)
        out["nodes"] = int(np.isfinite(g.depth_m).sum())
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--mcap-max", type=int, default=200_000, help="largest size written and read as MCAP")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.mcap_max)))
        return 0
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        res = subprocess.run(
            [sys.executable, __file__, "--one", str(n), "--mcap-max", str(args.mcap_max)],
            capture_output=True, text=True, check=True,
        )
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    cols = ["soundings", "reach_m", "nodes", "mcap_mb", "read_s", "read_cpu_s", "grid_s", "grid_cpu_s",
            "coverage_s", "peak_rss_mb"]
    print(" ".join(f"{c:>12}" for c in cols))
    for r in rows:
        print(" ".join(f"{r.get(c, '-')!s:>12}" for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
