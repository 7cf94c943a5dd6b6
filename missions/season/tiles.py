"""A season's depth map in tiles on ``dask.distributed``: today's kriging, the same answer.

The map's model is fitted once, on a worker, from a bounded sample of the selection
(:func:`fit_selection_model`: blocks of consecutive soundings, so the nugget's short
lags are there): the variogram and the cross-validated sigma scale of
``gridding.fit_model``, and the bins' lattice (multiples of the bin size in the map
CRS). Every tile is then gridded by ``gridding.grid_depth`` itself with that model, from
the soundings of the tile plus a halo, which a worker reads from the tile's own
partitions. A node's estimate depends only on its neighbour search (the ``4k`` nearest
bins, ``_quadrant_neighbours``) and on the bins, so a tile's node is exactly the whole
map's node when the farthest candidate is nearer than the edge of what was read: each
tile checks that for every node and, where it does not hold, reads again with twice the
halo. Stitching is then a copy, with no seam. ``grid_single`` is the same computation
in one process (the reference the tests and ``benchmarks/season.py`` compare with).

dask and pyarrow are imported inside the functions (the ``season`` extra).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missions.season.dataset import Selection, read_box
from missions.survey.errors import NoSoundingsError, SurveyInputError
from missions.survey.gridding import DEFAULT_BIN_M, GridSpec, Variogram

FloatArray = npt.NDArray[np.float64]

#: Soundings the model is fitted on, at most (blocks of BLOCK consecutive soundings).
MODEL_SAMPLE = 400_000
BLOCK = 512
DEFAULT_TILE_M = 500.0
DEFAULT_HALO_M = 100.0


@dataclass(frozen=True, slots=True)
class Model:
    variogram: Variogram
    sigma_scale: float
    bin_m: float
    origin: tuple[float, float]  # the bins' lattice: multiples of bin_m from here
    n_sample: int


@dataclass(frozen=True, slots=True)
class TileJob:
    full: tuple[float, float, float, float]  # the selection's extent: a halo never needs more
    spec: GridSpec  # the tile's nodes (a window of the map's grid)
    row0: int
    col0: int
    model: Model
    k: int
    max_distance_m: float
    halo_m: float


@dataclass(frozen=True, slots=True)
class TileResult:
    row0: int
    col0: int
    depth_m: FloatArray
    sigma_m: FloatArray
    soundings: int
    halo_m: float  # the halo the tile needed
    pid: int
    peak_rss_bytes: int
    cpu_s: float  # this tile's CPU time on its worker


@dataclass(slots=True)
class SeasonGrid:
    spec: GridSpec
    epsg: int
    depth_m: FloatArray
    sigma_m: FloatArray
    model: Model
    tiles: int = 0
    halo_max_m: float = 0.0
    peak_rss_by_worker: dict[str, int] = field(default_factory=dict)
    cpu_s_by_worker: dict[str, float] = field(default_factory=dict)
    model_s: float = 0.0  # wall time of the model (sampling and fit)
    tiles_s: float = 0.0  # wall time of the tiles


def map_spec(sel: Selection, resolution_m: float, max_distance_m: float) -> GridSpec:
    """The map's grid: the selection's extent plus ``max_distance_m``, nodes on multiples of
    the resolution (maps of one dataset line up)."""
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise SurveyInputError(f"--resolution: expected a finite number > 0, got {resolution_m}")
    minx, miny, maxx, maxy = sel.extent()
    r = resolution_m
    x0 = math.floor((minx - max_distance_m) / r) * r
    x1 = math.ceil((maxx + max_distance_m) / r) * r
    y0 = math.floor((miny - max_distance_m) / r) * r
    y1 = math.ceil((maxy + max_distance_m) / r) * r
    spec = GridSpec.covering(x0, y0, x1, y1, r)
    if spec.nx * spec.ny > 400_000_000:
        raise SurveyInputError(f"--resolution: {r} m makes a {spec.nx} x {spec.ny} grid; choose a coarser one "
                               "or a --reach")
    return spec


def model_stride(sel: Selection) -> int:
    """One block of BLOCK consecutive soundings in ``stride`` goes into the model's sample."""
    return max(1, math.ceil(sel.rows / MODEL_SAMPLE))


def sample_parts(sel: Selection, first: int, stop: int, stride: int) -> dict[str, Any]:
    """The model's sample from partitions ``first:stop`` (one task; read one file at a time)."""
    import pyarrow.parquet as pq

    rank = {r: i for i, r in enumerate(sel.run_order)}
    keep: dict[str, list[Any]] = {c: [] for c in ("x_m", "y_m", "depth_m", "seq", "run")}
    for rel, _ext, _rows in sel.parts[first:stop]:
        t = pq.read_table(Path(sel.root) / rel, columns=["x_m", "y_m", "depth_m", "seq", "flags", "run_id", "t_ns"])
        seq = t.column("seq").to_numpy()
        m = ((seq // BLOCK) % stride == 0) & ((t.column("flags").to_numpy() & 1) == 0)
        if sel.since_ns is not None:
            m &= t.column("t_ns").to_numpy() >= sel.since_ns
        if sel.until_ns is not None:
            m &= t.column("t_ns").to_numpy() < sel.until_ns
        idx = np.flatnonzero(m)
        for c in ("x_m", "y_m", "depth_m", "seq"):
            keep[c].append(t.column(c).to_numpy()[idx])
        rid = str(t.column("run_id")[0]) if t.num_rows else ""  # one run per partition file
        keep["run"].append(np.full(len(idx), rank.get(rid, -1), np.int64))
    return {c: np.concatenate(v) if v else np.zeros(0) for c, v in keep.items()}


def fit_sample(sel: Selection, samples: list[dict[str, Any]], *, bin_m: float = DEFAULT_BIN_M,
               k: int = 32) -> Model:
    """``gridding.fit_model`` on the samples, in acquisition order (runs by start, then ``seq``)."""
    from missions.survey.gridding import fit_model

    cat = {c: np.concatenate([s[c] for s in samples]) for c in ("x_m", "y_m", "depth_m", "seq", "run")}
    order = np.lexsort((cat["seq"], cat["run"]))
    x, y, z = (np.asarray(cat[c], float)[order] for c in ("x_m", "y_m", "depth_m"))
    if len(z) < 10:
        raise NoSoundingsError(f"{sel.root}: {len(z)} valid soundings selected; need at least 10 to grid")
    vario, scale = fit_model(x, y, z, bin_m=bin_m, k=k)
    minx, miny, _, _ = sel.extent()
    origin = (math.floor(minx / bin_m) * bin_m, math.floor(miny / bin_m) * bin_m)
    return Model(vario, scale, bin_m, origin, len(z))


def fit_selection_model(sel: Selection, *, bin_m: float = DEFAULT_BIN_M, k: int = 32) -> Model:
    """The map's model in one process: a bounded sample, whole blocks of consecutive soundings of
    every run, one block in ``model_stride``; ``grid_season`` samples on the workers in parallel,
    with the same answer."""
    return fit_sample(sel, [sample_parts(sel, 0, len(sel.parts), model_stride(sel))], bin_m=bin_m, k=k)


def _neighbour_reach(bx: FloatArray, by: FloatArray, gx: FloatArray, gy: FloatArray, k_search: int,
                     support_m: float) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """For each node: is a bin within ``support_m`` (it is kriged), and, for those, how far is
    its ``k_search``-th nearest bin (the farthest the neighbour search looks)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.column_stack([bx, by]))
    q = np.column_stack([gx, gy])
    near, _ = tree.query(q, k=1, distance_upper_bound=support_m)
    mask = np.isfinite(np.asarray(near, float))
    far = np.full(len(q), np.nan)
    sel = np.flatnonzero(mask)
    for a in range(0, len(sel), 8192):
        idx = sel[a:a + 8192]
        d, _ = tree.query(q[idx], k=k_search)
        far[idx] = np.asarray(d, float).reshape(len(idx), -1)[:, -1]
    return mask, far


def _grid(x: FloatArray, y: FloatArray, z: FloatArray, spec: GridSpec, model: Model, k: int,
          max_distance_m: float, check: Callable[[FloatArray, FloatArray, FloatArray, int], bool] | None,
          ) -> tuple[FloatArray, FloatArray] | None:
    """Krige ``spec``'s nodes with ``grid_depth`` and the map's model; None if ``check`` fails."""
    from missions.survey.depthmap import TRACK_ONLY_HALF_WIDTH_M
    from missions.survey.gridding import bin_soundings, grid_depth

    bins = bin_soundings(x, y, z, model.bin_m, model.origin)
    gx, gy = spec.centres()
    kk = min(k, len(bins.z))
    k_search = min(len(bins.z), 4 * kk)
    # The nodes kriged: within the no-plan map's half-width of the track (depthmap.py) of a bin,
    # and never beyond max_distance_m.
    support = min(max_distance_m, TRACK_ONLY_HALF_WIDTH_M)
    mask, reach = _neighbour_reach(bins.x, bins.y, gx.ravel(), gy.ravel(), k_search, support)
    if check is not None and not check(gx.ravel()[mask], gy.ravel()[mask], reach[mask], len(bins.z)):
        return None
    g = grid_depth(x, y, z, spec, mask.reshape(spec.ny, spec.nx), bin_m=model.bin_m, k=k,
                   max_distance_m=max_distance_m, variogram=model.variogram, sigma_scale=model.sigma_scale,
                   bin_origin=model.origin)
    return g.depth_m, g.sigma_m


def _aligned(box: tuple[float, float, float, float], model: Model) -> tuple[float, float, float, float]:
    """The box grown to whole bins of the lattice: a bin is read whole or not at all."""
    b, (ox, oy) = model.bin_m, model.origin
    return (ox + math.floor((box[0] - ox) / b) * b, oy + math.floor((box[1] - oy) / b) * b,
            ox + math.ceil((box[2] - ox) / b) * b, oy + math.ceil((box[3] - oy) / b) * b)


def grid_tile(job: TileJob, sel: Selection) -> TileResult:
    """Grid one tile on a worker: read its halo'd box of ``sel``, krige, check the halo, widen if short."""
    import resource

    cpu0 = time.process_time()
    s = job.spec
    xa, xb = s.x0_m, s.x0_m + (s.nx - 1) * s.resolution_m
    yb, ya = s.y0_m, s.y0_m - (s.ny - 1) * s.resolution_m
    halo = job.halo_m
    while True:
        box = _aligned((xa - halo, ya - halo, xb + halo, yb + halo), job.model)
        whole = box[0] <= job.full[0] and box[1] <= job.full[1] and box[2] > job.full[2] and box[3] > job.full[3]
        d = read_box(sel, box)
        need = [0.0]

        def check(qx: FloatArray, qy: FloatArray, reach: FloatArray, n_bins: int, box: Any = box,
                  whole: bool = whole, need: list[float] = need, halo: float = halo) -> bool:
            if whole or not len(qx):
                return True
            if n_bins < 4 * job.k:
                need[0] = halo * 2
                return False
            margin = np.minimum.reduce([qx - box[0], box[2] - qx, qy - box[1], box[3] - qy])
            short = reach >= margin
            if short.any():
                need[0] = halo + float(np.max(reach[short] - margin[short]))
            return not bool(short.any())

        if len(d["depth_m"]) == 0:
            out: tuple[FloatArray, FloatArray] | None = (np.full((s.ny, s.nx), np.nan), np.full((s.ny, s.nx), np.nan))
        else:
            out = _grid(d["x_m"], d["y_m"], d["depth_m"], s, job.model, job.k, job.max_distance_m, check)
        if out is not None:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            return TileResult(job.row0, job.col0, out[0], out[1], len(d["depth_m"]), halo, os.getpid(), peak,
                              time.process_time() - cpu0)
        halo = max(2 * halo, need[0] + 2 * job.model.bin_m)


def tile_jobs(sel: Selection, spec: GridSpec, model: Model, *, k: int, max_distance_m: float,
              tile_m: float, halo_m: float) -> list[TileJob]:
    """The map's grid cut into tiles of ``tile_m``; tiles no sounding can reach are left out."""
    n = max(1, int(round(tile_m / spec.resolution_m)))
    full = sel.extent()
    jobs = []
    exts = np.array([p[1] for p in sel.parts], float)
    for r0 in range(0, spec.ny, n):
        for c0 in range(0, spec.nx, n):
            ts = GridSpec(spec.x0_m + c0 * spec.resolution_m, spec.y0_m - r0 * spec.resolution_m,
                          spec.resolution_m, min(n, spec.nx - c0), min(n, spec.ny - r0))
            xa, yb = ts.x0_m, ts.y0_m
            xb, ya = xa + (ts.nx - 1) * ts.resolution_m, yb - (ts.ny - 1) * ts.resolution_m
            m = max_distance_m
            hit = (exts[:, 0] <= xb + m) & (exts[:, 2] >= xa - m) & (exts[:, 1] <= yb + m) & (exts[:, 3] >= ya - m)
            if not hit.any():
                continue
            jobs.append(TileJob(full, ts, r0, c0, model, k, max_distance_m, halo_m))
    return jobs


def connect(*, workers: int | None, scheduler: str | None, timeout_s: float = 10.0) -> tuple[Any, Any]:
    """A ``dask.distributed`` client: to ``scheduler``, or to a LocalCluster of ``workers``
    single-threaded processes (default: one per core). Returns ``(client, cluster or None)``."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout=timeout_s), None  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError, ValueError) as err:
            raise SurveyInputError(f"--scheduler: no dask scheduler answered at {scheduler} "
                                   f"within {timeout_s:g} s ({type(err).__name__}: {err})") from err
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise SurveyInputError(f"--workers: expected 1 or more, got {n}")
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)  # type: ignore[no-untyped-call]
    return Client(cluster), cluster  # type: ignore[no-untyped-call]


def grid_season(sel: Selection, client: Any, *, resolution_m: float = 2.0, k: int = 32,
                max_distance_m: float = 20.0, tile_m: float = DEFAULT_TILE_M, halo_m: float = DEFAULT_HALO_M,
                progress: Callable[[int, int], None] | None = None,
                on_tile: Callable[[TileResult], None] | None = None) -> SeasonGrid:
    """The map of ``sel``, tile by tile on ``client``'s workers, stitched.

    A worker lost mid-run loses only its tiles in flight; the scheduler runs them again on
    another (``retries``), and a tile's answer does not depend on where it ran."""
    from distributed import as_completed

    if not (math.isfinite(tile_m) and tile_m > 0) or not (math.isfinite(halo_m) and halo_m > 0):
        raise SurveyInputError(f"--tile/--halo: expected finite numbers > 0 (m), got {tile_m}, {halo_m}")
    spec = map_spec(sel, resolution_m, max_distance_m)
    t0 = time.perf_counter()
    # The selection (the catalogue's partition list) goes to the workers once, not per task.
    sel_f = client.scatter(sel, broadcast=True)
    n = max(1, len(client.scheduler_info().get("workers", {})))
    cuts = np.linspace(0, len(sel.parts), min(len(sel.parts), 4 * n) + 1).astype(int)
    stride = model_stride(sel)
    samples = [client.submit(sample_parts, sel_f, int(a), int(b), stride, pure=False, retries=2)
               for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    model = client.submit(fit_sample, sel_f, samples, k=k, pure=False, retries=2).result()
    t_model = time.perf_counter() - t0
    jobs = tile_jobs(sel, spec, model, k=k, max_distance_m=max_distance_m, tile_m=tile_m, halo_m=halo_m)
    depth = np.full((spec.ny, spec.nx), np.nan)
    sigma = np.full((spec.ny, spec.nx), np.nan)
    out = SeasonGrid(spec, sel.epsg, depth, sigma, model, tiles=len(jobs), model_s=t_model)
    futures = [client.submit(grid_tile, j, sel_f, pure=False, retries=2) for j in jobs]
    done = 0
    for _fut, res in as_completed(futures, with_results=True):  # type: ignore[no-untyped-call]
        r: TileResult = res
        depth[r.row0:r.row0 + r.depth_m.shape[0], r.col0:r.col0 + r.depth_m.shape[1]] = r.depth_m
        sigma[r.row0:r.row0 + r.sigma_m.shape[0], r.col0:r.col0 + r.sigma_m.shape[1]] = r.sigma_m
        out.halo_max_m = max(out.halo_max_m, r.halo_m)
        key = str(r.pid)
        out.peak_rss_by_worker[key] = max(out.peak_rss_by_worker.get(key, 0), r.peak_rss_bytes)
        out.cpu_s_by_worker[key] = out.cpu_s_by_worker.get(key, 0.0) + r.cpu_s
        done += 1
        if progress is not None:
            progress(done, len(jobs))
        if on_tile is not None:
            on_tile(r)
    out.tiles_s = time.perf_counter() - t0 - t_model
    return out


def grid_single(sel: Selection, model: Model, *, resolution_m: float = 2.0, k: int = 32,
                max_distance_m: float = 20.0) -> tuple[GridSpec, FloatArray, FloatArray]:
    """The same map in one process, from every sounding at once (the reference)."""
    spec = map_spec(sel, resolution_m, max_distance_m)
    d = read_box(sel, None)
    out = _grid(d["x_m"], d["y_m"], d["depth_m"], spec, model, k, max_distance_m, None)
    assert out is not None
    return spec, out[0], out[1]

