"""A monster map: a shared river densified to ~1,000,000 vertices, planned end to end.

The river's boundary is densified with collinear points (``shapely.segmentize``),
so the shape is the original one but the GeoJSON is ~40 MB. ``riverine plan``
runs in a child process; its wall time and peak RSS are printed. The target
(issue 16): it plans, or is refused with a clear message, in <= 30 s within
1.5 GB (a Pi has 4 GB and is ~4x slower per core than a laptop).

    python benchmarks/map_bounds.py [--river NAME] [--vertices 1000000] [--pattern lcover]
                                    [--spacing 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RIVERS = ROOT.parent.parent / "shared" / "rivers"
if not DEFAULT_RIVERS.exists():
    DEFAULT_RIVERS = Path("/work/shared/rivers")


def densified_map(river: Path, vertices: int, out: Path) -> int:
    """Write ``river`` with its boundary densified to about ``vertices`` points; returns the count."""
    import shapely
    from shapely.geometry import mapping, shape

    doc = json.loads(river.read_text())
    feat = doc["features"][0] if doc.get("type") == "FeatureCollection" else doc
    geom = shape(feat["geometry"])
    step = geom.boundary.length / vertices
    dense = shapely.segmentize(geom, step)
    feat = {"type": "Feature", "properties": feat.get("properties", {}), "geometry": mapping(dense)}
    out.write_text(json.dumps(feat))
    return int(shapely.get_num_coordinates(dense))


def run(river: Path, vertices: int, pattern: str, spacing: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{river.stem}_dense.geojson"
        n = densified_map(river, vertices, src)
        plan = Path(tmp) / "dense.plan"
        cmd = [sys.executable, "-c", "import sys; from onboard.cli.main import main; sys.exit(main(sys.argv[1:]))",
               "plan", str(src), "--pattern", pattern, "--spacing", str(spacing), "-o", str(plan), "--json"]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        _pid, status, usage = os.wait4(proc.pid, 0)
        elapsed = time.monotonic() - t0
        out = proc.stdout.read() if proc.stdout else ""
        err = proc.stderr.read() if proc.stderr else ""
        code = os.waitstatus_to_exitcode(status)
        result: dict[str, Any] = {
            "river": river.stem, "vertices": n, "geojson_mb": round(src.stat().st_size / 1e6, 1),
            "pattern": pattern, "spacing_m": spacing, "exit_code": code,
            "elapsed_s": round(elapsed, 2), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            # CPU time is what a busy machine does not inflate (wall time is, by the other jobs).
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
        }
        if code == 0:
            summary = json.loads(out)
            result["covered_reachable_pct"] = summary["metrics"].get("covered_reachable_pct")
            result["warnings"] = summary.get("warnings", [])
        else:
            result["message"] = err.strip().splitlines()[-1] if err.strip() else ""
        return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--river", default="rhine_ketsch_mannheim_de")
    ap.add_argument("--rivers", type=Path, default=DEFAULT_RIVERS)
    ap.add_argument("--vertices", type=int, default=1_000_000)
    ap.add_argument("--pattern", default="lcover")
    ap.add_argument("--spacing", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = run(args.rivers / f"{args.river}.geojson", args.vertices, args.pattern, args.spacing)
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"{r['river']}: {r['vertices']} vertices ({r['geojson_mb']} MB GeoJSON), {r['pattern']} "
              f"s={r['spacing_m']:g} m: exit {r['exit_code']} in {r['elapsed_s']} s ({r['cpu_s']} s CPU), "
              f"peak RSS {r['peak_rss_mb']} MB (target <= 30 s, <= 1500 MB)")
        if "message" in r:
            print(f"  {r['message']}")
        elif r.get("covered_reachable_pct") is not None:
            print(f"  covered {r['covered_reachable_pct']} % of the reachable water")
    return 0


if __name__ == "__main__":
    sys.exit(main())
