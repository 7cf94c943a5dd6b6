"""Two simulated boats against one on the demo's Neckar reach (issue 24): the time the
reach takes (target: two boats <= 0.6 x one boat's) and the merged depth map against the
single boat's (target: equal within its uncertainty).

    python benchmarks/fleet_demo.py [--out DIR] [--speedup 40] [--boats 2] [--json]

Runs ``riverine demo --crosslines 0`` (one boat: no check lines, the fleet's only are its
seams') and ``riverine demo --boats N`` and compares their simulated mission times (the
slowest boat's for the fleet) and their corrected products' bed.tif node by node:
|z_fleet - z_one| against the combined 95 % TVU, sqrt(tvu_one^2 + tvu_fleet^2), on the
nodes both have.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _demo(out: Path, speedup: float, extra: list[str]) -> dict[str, Any]:
    r = subprocess.run([sys.executable, "-m", "onboard.cli", "demo", "--out", str(out), "--speedup", str(speedup),
                        "--json", *extra], capture_output=True, text=True, timeout=1800, check=False)
    if r.returncode != 0:
        raise SystemExit(f"riverine demo {' '.join(extra)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return dict(json.loads(r.stdout))


def _grid(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float, float]]:
    import tifffile

    with tifffile.TiffFile(path) as tif:
        data = tif.asarray()
        page = tif.pages[0]
        scale = page.tags["ModelPixelScaleTag"].value
        tie = page.tags["ModelTiepointTag"].value
    z, tvu = (data[..., 0], data[..., 1]) if data.ndim == 3 and data.shape[-1] == 2 else (data[0], data[1])
    return np.asarray(z, float), np.asarray(tvu, float), (float(tie[3]), float(tie[4]), float(scale[0]),
                                                         float(scale[1]))


def compare(one: Path, fleet: Path) -> dict[str, float]:
    z1, t1, (x1, y1, dx1, dy1) = _grid(one)
    z2, t2, (x2, y2, dx2, dy2) = _grid(fleet)
    rows, cols = np.nonzero(np.isfinite(z2))
    x = x2 + (cols + 0.5) * dx2
    y = y2 - (rows + 0.5) * dy2
    c1 = np.floor((x - x1) / dx1).astype(int)
    r1 = np.floor((y1 - y) / dy1).astype(int)
    inside = (r1 >= 0) & (r1 < z1.shape[0]) & (c1 >= 0) & (c1 < z1.shape[1])
    a = z1[r1[inside], c1[inside]]
    b = z2[rows[inside], cols[inside]]
    ta, tb = t1[r1[inside], c1[inside]], t2[rows[inside], cols[inside]]
    both = np.isfinite(a) & np.isfinite(b) & np.isfinite(ta) & np.isfinite(tb)
    d = np.abs(b[both] - a[both])
    tol = np.hypot(ta[both], tb[both])
    return {"common_nodes": int(both.sum()), "within_tvu_pct": round(100.0 * float((d <= tol).mean()), 2),
            "mean_abs_diff_m": round(float(d.mean()), 4), "p95_abs_diff_m": round(float(np.percentile(d, 95)), 4),
            "median_tvu95_m": round(float(np.median(tol)), 4)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("fleet-demo-bench"))
    ap.add_argument("--speedup", type=float, default=40.0)
    ap.add_argument("--boats", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    one = _demo(args.out / "one", args.speedup, ["--crosslines", "0"])
    fleet = _demo(args.out / "fleet", args.speedup, ["--boats", str(args.boats)])
    t1, tn = float(one["simulated_duration_s"]), float(fleet["simulated_duration_s"])
    res = {"one_boat_s": t1, "fleet_s": tn, "boats_s": [b["simulated_duration_s"] for b in fleet["boats"]],
           "fleet_to_one": round(tn / t1, 3),
           "map": compare(args.out / "one" / "bed.tif", args.out / "fleet" / "bed.tif")}
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"one boat: {t1:.0f} s simulated; {args.boats} boats: {tn:.0f} s (each {res['boats_s']}): "
              f"{res['fleet_to_one']:.3f} x one boat's time (target <= 0.6)")
        m = res["map"]
        print(f"merged bed vs one boat's on {m['common_nodes']} common nodes: {m['within_tvu_pct']:.1f} % within "
              f"the combined 95 % TVU (median {m['median_tvu95_m']:.3f} m); |diff| mean {m['mean_abs_diff_m']:.3f} m, "
              f"p95 {m['p95_abs_diff_m']:.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
