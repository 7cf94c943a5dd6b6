"""A synthetic season: ingest rate, tiled grid time on 1 and 2 workers, memory, same answer.

    .venv/bin/python benchmarks/season.py                  # 10^7 soundings, 30 km (minutes)
    .venv/bin/python benchmarks/season.py --soundings 300000 --length 6000   # small

The river is one shared channel ``--length`` m long (a gentle meander, 100 m wide, a
bed with a thalweg, bends and dunes), cut into reaches of 3 km; runs fly ten lines 10 m
apart along one reach at 2 m/s and 10 Hz (soundings generated along the runs' tracks
directly, with 5 cm depth and 10 cm position noise, not flown through the simulator),
as many runs as it takes to reach ``--soundings``, a day apart per round of the reaches.
Runs go through ``missions.season.dataset.ingest`` as ``survey ingest`` does (without
MCAP: the rate is the dataset's). The map is ``grid_season`` on a LocalCluster of 1 and
then 2 single-threaded worker processes; the peak RSS per worker is each process's own
``ru_maxrss``; the tiled-vs-single difference is on the first reach.
Prints a table, or ``--json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

EPSG = 32633
X0, Y0 = 500_000.0, 5_000_000.0
REACH_M = 3000.0
WIDTH_M = 100.0
T0_NS = 1_790_000_000_000_000_000


def centre(s: np.ndarray) -> np.ndarray:
    out: np.ndarray = 150.0 * np.sin(2 * np.pi * s / 2500.0)
    return out


def bed(s: np.ndarray, n: np.ndarray) -> np.ndarray:
    u = np.clip(n / (WIDTH_M / 2), -1, 1)
    bend = -np.sin(2 * np.pi * s / 2500.0)
    out: np.ndarray = (0.5 + (3.0 + np.sin(2 * np.pi * s / 900.0)) * (1 - u**2) * (1 + 0.4 * bend * u)
                       + 0.15 * np.sin(2 * np.pi * s / 23.0) * np.cos(2 * np.pi * n / 31.0))
    return out


def run_soundings(reach: int, k: int, length_m: float, seed: int) -> dict[str, np.ndarray]:
    """One run: ten lines along reach ``reach``, back and forth, 2 m/s, 10 Hz."""
    rng = np.random.default_rng(seed)
    s0, s1 = reach * REACH_M, min((reach + 1) * REACH_M, length_m)
    step = 2.0 / 10.0
    xs, ys, zs = [], [], []
    for i, off in enumerate(np.arange(-45.0, 45.1, 10.0) + rng.uniform(-1.5, 1.5)):
        s = np.arange(s0, s1, step)
        if i % 2:
            s = s[::-1]
        # the lines follow the channel: offset across the centreline's direction
        dy = np.gradient(centre(s), s)
        nx, ny = -dy / np.hypot(1, dy), 1 / np.hypot(1, dy)
        x = s + off * nx
        y = centre(s) + off * ny
        xs.append(x)
        ys.append(y)
        zs.append(bed(s, np.full_like(s, off)))
    x, y, z = (np.concatenate(v) for v in (xs, ys, zs))
    n = len(x)
    return {"x": X0 + x + rng.normal(0, 0.1, n), "y": Y0 + y + rng.normal(0, 0.1, n),
            "z": z + rng.normal(0, 0.05, n),
            "t": T0_NS + k * 86_400 * 10**9 + reach * 3_600 * 10**9 + (np.arange(n) * 1e8).astype(np.int64)}


def build(root: Path, soundings: int, length_m: float) -> tuple[float, int, int]:
    """The season's dataset; returns (ingest seconds, soundings stored, runs)."""
    from missions.season.dataset import Run, Soundings, ingest
    from missions.survey.frame import UtmFrame

    frame = UtmFrame(EPSG)
    reaches = max(1, math.ceil(length_m / REACH_M))
    total, runs, secs, k = 0, 0, 0.0, 0
    while total < soundings:
        for r in range(reaches):
            if total >= soundings:
                break
            d = run_soundings(r, k, length_m, seed=1000 * k + r)
            lon, lat = frame.to_lonlat(d["x"], d["y"])
            nan = np.full(len(lon), np.nan)
            s = Soundings(d["x"], d["y"], lon, lat, d["z"], nan, nan, nan, nan, d["t"],
                          np.zeros(len(lon), np.uint8), EPSG, "")
            run = Run(Path(f"synthetic-{k}-{r}.mcap"), f"{k:04d}{r:04d}{runs:08d}", f"boat{r % 4}", s)
            t0 = time.perf_counter()
            ingest(root, [run], f"r{r:02d}")
            secs += time.perf_counter() - t0
            total += s.n
            runs += 1
        k += 1
    return secs, total, runs


def grid(root: Path, workers: int, reach: list[str]) -> tuple[float, object]:
    from distributed import Client, LocalCluster

    from missions.season.dataset import select
    from missions.season.tiles import grid_season

    sel = select(root, reach=reach)
    with LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        t0 = time.perf_counter()
        g = grid_season(sel, client)
        return time.perf_counter() - t0, g


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--soundings", type=int, default=10_000_000)
    ap.add_argument("--length", type=float, default=30_000.0, help="river length in m (30000)")
    ap.add_argument("--dir", help="where to build the dataset (default: a temp dir, removed)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    load0 = round(os.getloadavg()[0], 1)  # a shared machine: the figures depend on it
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        root = Path(tmp) / "season"
        t_ingest, n, runs = build(root, args.soundings, args.length)
        print(f"ingested {n} soundings, {runs} runs in {t_ingest:.1f} s", file=sys.stderr)
        t1, g1 = grid(root, 1, [])
        print(f"1 worker: {t1:.1f} s", file=sys.stderr)
        t2, g2 = grid(root, 2, [])
        print(f"2 workers: {t2:.1f} s", file=sys.stderr)
        from missions.season.dataset import select
        from missions.season.tiles import grid_single

        _, gs = grid(root, 2, ["r00"])
        spec, d, s = grid_single(select(root, reach=["r00"]), gs.model)  # type: ignore[attr-defined]
        both = np.isfinite(d) & np.isfinite(gs.depth_m)  # type: ignore[attr-defined]
        same_mask = bool(np.array_equal(np.isfinite(d), np.isfinite(gs.depth_m)))  # type: ignore[attr-defined]
        dd = float(np.max(np.abs(d - gs.depth_m)[both]))  # type: ignore[attr-defined]
        ds = float(np.max(np.abs(s - gs.sigma_m)[both]))  # type: ignore[attr-defined]
        same12 = float(np.nanmax(np.abs(g1.depth_m - g2.depth_m)))  # type: ignore[attr-defined]
    peak1 = max(g1.peak_rss_by_worker.values()) / 2**20  # type: ignore[attr-defined]
    peak2 = max(g2.peak_rss_by_worker.values()) / 2**20  # type: ignore[attr-defined]
    res = {
        "soundings": n, "runs": runs, "river_km": args.length / 1000,
        "ingest_s": round(t_ingest, 2), "ingest_soundings_per_s": round(n / t_ingest),
        "grid_1_worker_s": round(t1, 2), "grid_2_workers_s": round(t2, 2), "ratio_2_to_1": round(t2 / t1, 3),
        "tiles": g1.tiles, "nodes": int(np.isfinite(g1.depth_m).sum()),  # type: ignore[attr-defined]
        "peak_rss_mb_per_worker_1": round(peak1, 1), "peak_rss_mb_per_worker_2": round(peak2, 1),
        "subset_nodes": int(both.sum()), "subset_same_nodes": same_mask,
        "subset_max_abs_depth_diff_m": dd, "subset_max_abs_sigma_diff_m": ds,
        "max_abs_diff_1_vs_2_workers_m": same12,
        "model_s_1_worker": round(g1.model_s, 2), "tiles_s_1_worker": round(g1.tiles_s, 2),  # type: ignore[attr-defined]
        "model_s_2_workers": round(g2.model_s, 2), "tiles_s_2_workers": round(g2.tiles_s, 2),  # type: ignore[attr-defined]
        "tile_cpu_s_1_worker": round(sum(g1.cpu_s_by_worker.values()), 1),  # type: ignore[attr-defined]
        "tile_cpu_s_by_worker_2": sorted(round(v, 1) for v in g2.cpu_s_by_worker.values()),  # type: ignore[attr-defined]
        "load_average_start_end": [load0, round(os.getloadavg()[0], 1)],
    }
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        targets = {"ratio_2_to_1": "<= 0.6", "peak_rss_mb_per_worker_2": "<= 1536",
                   "subset_max_abs_depth_diff_m": "<= 1e-6", "subset_max_abs_sigma_diff_m": "<= 1e-6"}
        for key, v in res.items():
            print(f"{key:34s} {v!s:>16s}  {targets.get(key, '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
