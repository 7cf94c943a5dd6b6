"""Candidate depth-gridding methods on the same data (the record behind docs/survey.md).

Methods, each in its own subprocess (time, peak RSS), all on the same soundings
and judged against the same truth over the covered water (within half a
footprint of the track): RMSE and the share of true depths within ±2σ.

- ``local``: missions.survey's local ordinary kriging (k nearest 2 m bins).
- ``sparse``: a sparse GP (DTC/projected process, inducing points on a grid at
  half the fitted range) with the same covariance, in numpy.
- ``exact``: the exact GP on all 2 m bins (the reference; small data only).
- ``pykrige``: PyKrige's OrdinaryKriging, moving window of 32 (needs pykrige).
- ``gstools``: GSTools' Ordinary kriging on all bins, exact (needs gstools).

pykrige and gstools are not dependencies of Riverine; install them to compare:
``pip install pykrige gstools``.

    python benchmarks/survey_methods.py [--data small,day] [--methods ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

DATASETS = {
    # name: (reach length m, width m, spacing m)
    "small": (600.0, 60.0, 10.0),  # ~16k soundings, the tests' reach
    "day": (1640.0, 120.0, 10.0),  # ~100k soundings
}
METHODS = ("local", "sparse", "exact", "pykrige", "gstools")


def _data(name: str):  # type: ignore[no-untyped-def]
    import numpy as np
    import shapely
    import survey_flight as sf

    from missions.survey.gridding import (
        DEFAULT_BIN_M,
        GridSpec,
        bin_soundings,
        empirical_variogram,
        fit_variogram,
    )

    length, width, spacing = DATASETS[name]
    reach = sf.meander_reach(length_m=length, width_m=width)
    plan = sf.lines_plan(reach, spacing_m=spacing)
    f = sf.fly(reach, plan, seed=11)
    spec = GridSpec.covering(*reach.water_local.bounds, 2.0)
    gx, gy = spec.centres()
    track = shapely.LineString(np.column_stack([f.x, f.y])).simplify(0.5).buffer(spacing / 2)
    eval_mask = shapely.contains_xy(reach.water_local.intersection(track), gx, gy)
    xq, yq = gx[eval_mask], gy[eval_mask]
    extent = float(np.hypot(np.ptp(f.x), np.ptp(f.y)))
    max_lag = float(np.clip(extent / 3.0, 10.0 * DEFAULT_BIN_M, 150.0))
    vario = fit_variogram(
        empirical_variogram(f.x, f.y, f.depth_m, max_lag_m=max_lag),
        min_range_m=DEFAULT_BIN_M, max_range_m=2 * max_lag,
    )
    bins = bin_soundings(f.x, f.y, f.depth_m, DEFAULT_BIN_M)
    return f, bins, vario, xq, yq, reach.truth(xq, yq)


def run(method: str, name: str) -> dict[str, object]:
    import numpy as np

    f, bins, vario, xq, yq, truth = _data(name)
    t0 = time.perf_counter()
    if method == "local":
        from missions.survey.gridding import krige

        d, s, _ = krige(bins, xq, yq, vario, k=32)
    elif method in ("sparse", "exact"):
        d, s = _gp(bins, xq, yq, vario, sparse=method == "sparse")
    elif method == "pykrige":
        from pykrige.ok import OrdinaryKriging

        ok = OrdinaryKriging(
            bins.x, bins.y, bins.z, variogram_model="exponential", nlags=30, enable_plotting=False,
        )
        d, var = ok.execute("points", xq, yq, backend="loop", n_closest_points=32)
        d, s = np.asarray(d), np.sqrt(np.maximum(np.asarray(var), 0))
    elif method == "gstools":
        import gstools as gs

        model = gs.Matern(dim=2, var=vario.sill_m2, len_scale=vario.range_m, nu=2.5, nugget=0.0)
        krig = gs.krige.Ordinary(model, cond_pos=[bins.x, bins.y], cond_val=bins.z,
                                 cond_err=vario.nugget_m2 / bins.count)
        d, var = krig([xq, yq], return_var=True)
        s = np.sqrt(np.maximum(var, 0))
    else:
        raise SystemExit(f"unknown method {method}")
    el = time.perf_counter() - t0
    err = d - truth
    return {
        "method": method, "data": name, "soundings": len(f.x), "bins": len(bins.z), "nodes": len(xq),
        "time_s": round(el, 2),
        "rmse_m": round(float(np.sqrt(np.mean(err**2))), 3),
        "within_2sigma": round(float(np.mean(np.abs(err) <= 2 * s)), 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
    }


def _gp(bins, xq, yq, vario, *, sparse: bool):  # type: ignore[no-untyped-def]
    """GP with a constant mean (a broad bias kernel), exact or DTC on inducing points."""
    import numpy as np
    from scipy.linalg import cho_factor, cho_solve

    def kern(ax, ay, bx, by):  # type: ignore[no-untyped-def]
        h = np.hypot(ax[:, None] - bx[None, :], ay[:, None] - by[None, :])
        return vario.covariance(h) + bias

    z = bins.z - bins.z.mean()
    bias = 10.0 * vario.sill_m2
    noise = vario.nugget_m2 / bins.count
    if not sparse:
        kff = kern(bins.x, bins.y, bins.x, bins.y)
        kff[np.diag_indices_from(kff)] += noise
        c = cho_factor(kff, lower=True)
        alpha = cho_solve(c, z)
        d = np.empty(len(xq))
        v = np.empty(len(xq))
        for i in range(0, len(xq), 2000):
            ks = kern(xq[i:i + 2000], yq[i:i + 2000], bins.x, bins.y)
            d[i:i + 2000] = ks @ alpha
            v[i:i + 2000] = vario.sill_m2 + bias - np.einsum("ij,ji->i", ks, cho_solve(c, ks.T))
        return d + bins.z.mean(), np.sqrt(np.maximum(v, 0))
    step = vario.range_m / 2
    ux, uy = np.meshgrid(np.arange(bins.x.min(), bins.x.max() + step, step),
                         np.arange(bins.y.min(), bins.y.max() + step, step))
    ux, uy = ux.ravel(), uy.ravel()
    from scipy.spatial import cKDTree

    near, _ = cKDTree(np.column_stack([bins.x, bins.y])).query(np.column_stack([ux, uy]))
    ux, uy = ux[near < step], uy[near < step]
    kuu = kern(ux, uy, ux, uy) + 1e-6 * vario.sill_m2 * np.eye(len(ux))
    a = kuu.copy()
    b = np.zeros(len(ux))
    for i in range(0, len(z), 4000):
        kuf = kern(ux, uy, bins.x[i:i + 4000], bins.y[i:i + 4000])
        w = kuf / noise[i:i + 4000]
        a += w @ kuf.T
        b += w @ z[i:i + 4000]
    ca = cho_factor(a, lower=True)
    cu = cho_factor(kuu, lower=True)
    m = cho_solve(ca, b)
    d = np.empty(len(xq))
    v = np.empty(len(xq))
    for i in range(0, len(xq), 2000):
        ksu = kern(xq[i:i + 2000], yq[i:i + 2000], ux, uy)
        d[i:i + 2000] = ksu @ m
        q = np.einsum("ij,ji->i", ksu, cho_solve(cu, ksu.T))
        v[i:i + 2000] = vario.sill_m2 + bias - q + np.einsum("ij,ji->i", ksu, cho_solve(ca, ksu.T))
    return d + bins.z.mean(), np.sqrt(np.maximum(v, 0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="small,day")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--timeout", type=float, default=300.0, help="per method and data set, s")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run(*args.one)))
        return 0
    rows: list[dict[str, object]] = []
    for name in args.data.split(","):
        for method in args.methods.split(","):
            if method == "exact" and name != "small" or method == "gstools" and name != "small":
                rows.append({"method": method, "data": name, "note": "skipped: O(n^3) on all bins"})
                continue
            try:
                res = subprocess.run([sys.executable, __file__, "--one", method, name],
                                     capture_output=True, text=True, timeout=args.timeout)
            except subprocess.TimeoutExpired:
                rows.append({"method": method, "data": name, "note": f"over {args.timeout:.0f} s"})
                continue
            if res.returncode != 0:
                last = (res.stderr.strip().splitlines() or ["failed"])[-1]
                rows.append({"method": method, "data": name, "note": last[:60]})
                continue
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
            print(rows[-1], file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    cols = ["data", "method", "soundings", "bins", "nodes", "time_s", "rmse_m", "within_2sigma", "peak_rss_mb"]
    print(" ".join(f"{c:>13}" for c in cols))
    for r in rows:
        if "note" in r:
            print(f"{r['data']!s:>13} {r['method']!s:>13} {r['note']}")
        else:
            print(" ".join(f"{r.get(c, '-')!s:>13}" for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
