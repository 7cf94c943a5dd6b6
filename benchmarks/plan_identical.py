"""Plan time (wall and CPU) per river and pattern, and a fingerprint of every plan.

For speed work that must not change any plan: each (map, pattern) is planned in
its own process; the plan's waypoints, roles and lines are saved, and compared
with an earlier run's (bit for bit, else the largest waypoint difference in m).

    python benchmarks/plan_identical.py --save DIR [--compare DIR] [--only NAME]
                                        [--patterns lcover,tcover] [--no-raster]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from plan import DEFAULT_RIVERS, PATTERNS, RASTER_ENDS, run, select_maps  # noqa: E402


def _one(map_path: str, pattern: str, spacing: float, out: str, queue: Any) -> None:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from missions.planner.base import PlanParams
    from missions.planner.pipeline import plan_path
    from missions.river.maps import load_map

    ends = RASTER_ENDS.get(Path(map_path).stem, (None, None))
    w0, c0 = time.monotonic(), time.process_time()
    river = load_map(map_path, start=ends[0], end=ends[1])
    w1, c1 = time.monotonic(), time.process_time()
    path = plan_path(river, pattern, PlanParams(spacing_m=spacing))
    w2, c2 = time.monotonic(), time.process_time()
    pts = np.ascontiguousarray(path.pts, dtype=float)
    lines = np.asarray([-1 if ln is None else ln for ln in path.lines], int)
    np.savez(out, pts=pts, roles=np.asarray(path.roles), lines=lines)
    h = hashlib.sha256(pts.tobytes())
    h.update("\n".join(path.roles).encode())
    h.update(lines.tobytes())
    queue.put({"map": Path(map_path).name, "pattern": pattern, "load_wall_s": round(w1 - w0, 3),
               "plan_wall_s": round(w2 - w1, 3), "plan_cpu_s": round(c2 - c1, 3),
               "end_to_end_wall_s": round(w2 - w0, 3), "end_to_end_cpu_s": round(c2 - c0, 3),
               "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
               "waypoints": len(pts), "sha256": h.hexdigest()})


def compare(old_dir: Path, new: Path) -> str:
    """'identical', 'max Δ … m' (same shape, float order changed) or what differs."""
    import numpy as np

    old = old_dir / new.name
    if not old.exists():
        return "no earlier plan"
    a, b = np.load(old), np.load(new)
    if a["pts"].shape != b["pts"].shape:
        return f"DIFFERENT: {len(a['pts'])} → {len(b['pts'])} waypoints"
    if list(a["roles"]) != list(b["roles"]) or not np.array_equal(a["lines"], b["lines"]):
        return "DIFFERENT roles/lines"
    if np.array_equal(a["pts"], b["pts"]):
        return "identical"
    return f"max Δ {float(np.abs(a['pts'] - b['pts']).max()):.3g} m"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rivers", type=Path, default=DEFAULT_RIVERS)
    ap.add_argument("--spacing", type=float, default=10.0)
    ap.add_argument("--only", help="substring of the map file names to run")
    ap.add_argument("--patterns", default=",".join(PATTERNS))
    ap.add_argument("--no-raster", action="store_true", help="the polygons only")
    ap.add_argument("--save", type=Path, required=True, help="directory for the plans and times.json")
    ap.add_argument("--compare", type=Path, help="a directory saved by an earlier run")
    args = ap.parse_args()
    maps = select_maps(args.rivers, raster=not args.no_raster, only=args.only)
    args.save.mkdir(parents=True, exist_ok=True)
    old_rows: dict[tuple[str, str], dict[str, Any]] = {}
    if args.compare and (args.compare / "times.json").exists():
        old_rows = {(r["map"], r["pattern"]): r for r in json.loads((args.compare / "times.json").read_text())}
    rows = []
    print(f"{'map':34} {'pattern':12} {'wall s':>13} {'CPU s':>13} {'e2e CPU s':>13} {'RSS MB':>7}  plan", flush=True)
    for map_path in maps:
        for pat in args.patterns.split(","):
            out = args.save / f"{map_path.stem}.{pat}.npz"
            r = run(map_path, pat, args.spacing, _one, (str(out),))
            rows.append(r)
            if "error" in r:
                print(f"{map_path.name:34} {pat:12} ERROR {r['error']}", flush=True)
                continue
            o = old_rows.get((r["map"], pat), {})

            def cell(key: str, r: dict[str, Any] = r, o: dict[str, Any] = o) -> str:
                return f"{o[key]:5.2f} → {r[key]:5.2f}" if key in o else f"{r[key]:13.2f}"

            same = compare(args.compare, out) if args.compare else r["sha256"][:12]
            print(f"{r['map']:34} {pat:12} {cell('plan_wall_s'):>13} {cell('plan_cpu_s'):>13} "
                  f"{cell('end_to_end_cpu_s'):>13} {r['peak_rss_mb']:7.0f}  {same}", flush=True)
    (args.save / "times.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
