"""Depth gridding: a local Gaussian process (ordinary kriging) on nearest neighbours.

An exact GP on a day's survey (10^5–10^6 soundings) costs O(n^3) time and O(n^2)
memory: out of reach on a Pi. Measured alternatives are recorded in
``docs/survey.md``; what this module does:

1. **Bin** the soundings into small cells (``bin_m``) and keep, per cell, the mean
   position, the mean depth and the count. A bin of *n* soundings is one
   observation whose noise variance is ``nugget / n``. At 10 Hz and 2 m/s a 1 m
   bin holds ~5 soundings, so this shrinks the data five-fold without losing
   information the map can show at metre resolution.
2. **Fit a variogram** (Matérn 5/2 covariance plus nugget) to the raw soundings: a
   random subsample gives the long lags, consecutive soundings along the track
   give the short lags, where the nugget (sounder noise) lives.
3. **Krige each grid node** from its ``k`` nearest bins (scipy's cKDTree), with an
   unknown local mean (ordinary kriging), batched so the linear algebra runs in
   numpy's stacked solver. The variance is that of the latent depth (the bed),
   not of a new noisy sounding, so the ±2σ band is the one to compare with truth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from missions.survey.errors import NoSoundingsError, SurveyInputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_SQRT5 = float(np.sqrt(5.0))

# 2 m bins hold ~10 pings at 2 m/s and 10 Hz. Measured on a synthetic reach with
# 10 m line spacing (docs/survey.md): 1 m bins left 32 neighbours crowded along the
# nearest line (RMSE 0.21 m), 2 m bins reach across lines (0.14 m) in less time.
DEFAULT_BIN_M = 2.0
# Cross-validation leaves out whole stretches of track this long (see calibrate_sigma).
PASS_M = 150.0


def matern52(h_over_range: FloatArray) -> FloatArray:
    """Matérn 5/2 correlation: twice differentiable, a smooth bed with room for bedforms.

    Measured against Matérn 5/2 on the simulator's beds (docs/survey.md): lower
    RMSE (0.071-0.085 m against 0.076-0.091 m) and a sigma closer to calibrated.
    """
    r = _SQRT5 * h_over_range
    out: FloatArray = (1.0 + r + r * r / 3.0) * np.exp(-r)
    return out


@dataclass(frozen=True, slots=True)
class Variogram:
    """Nugget (sounder noise variance) plus a Matérn 5/2 structure.

    ``gamma(h) = nugget + sill * (1 - rho(h / range))``; depths in metres, so the
    variances are in m^2.
    """

    nugget_m2: float
    sill_m2: float
    range_m: float

    def covariance(self, h_m: FloatArray) -> FloatArray:
        """Covariance of the latent depth at lag ``h_m`` (excludes the nugget)."""
        out: FloatArray = self.sill_m2 * matern52(np.asarray(h_m, float) / self.range_m)
        return out

    def gamma(self, h_m: FloatArray) -> FloatArray:
        h = np.asarray(h_m, float)
        out: FloatArray = np.where(h > 0, self.nugget_m2 + self.sill_m2 - self.covariance(h), 0.0)
        return out

    def to_dict(self) -> dict[str, float | str]:
        return {
            "model": "matern52+nugget",
            "nugget_m2": self.nugget_m2,
            "sill_m2": self.sill_m2,
            "range_m": self.range_m,
        }


@dataclass(frozen=True, slots=True)
class EmpiricalVariogram:
    lag_m: FloatArray
    gamma_m2: FloatArray
    pairs: IntArray


def empirical_variogram(
    x: FloatArray,
    y: FloatArray,
    z: FloatArray,
    *,
    max_lag_m: float,
    min_lag_m: float = 0.5,
    n_bins: int = 30,
    sample: int = 3000,
    seed: int = 0,
) -> EmpiricalVariogram:
    """Semivariances binned by lag: random pairs for the long lags, track neighbours for the short.

    ``x, y, z`` must be in acquisition order (consecutive soundings along the track).
    """
    n = len(z)
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(n, sample), replace=False)
    xs, ys, zs = x[idx], y[idx], z[idx]
    iu, ju = np.triu_indices(len(idx), k=1)
    h = np.hypot(xs[iu] - xs[ju], ys[iu] - ys[ju])
    dz2 = (zs[iu] - zs[ju]) ** 2
    # Consecutive soundings: lags of a few decimetres, which a random sample of a
    # large survey almost never draws.
    h_seq = np.hypot(np.diff(x), np.diff(y))
    dz2_seq = np.diff(z) ** 2
    # Geometric lag bins: fine near zero, where the nugget and the local
    # structure that kriging uses are decided.
    edges = np.concatenate([[0.0], np.geomspace(min_lag_m, max_lag_m, n_bins)])
    keep = h_seq < edges[1] * 4.0
    h = np.concatenate([h_seq[keep], h])
    dz2 = np.concatenate([dz2_seq[keep], dz2])
    which = np.digitize(h, edges) - 1
    ok = (which >= 0) & (which < n_bins)
    counts = np.bincount(which[ok], minlength=n_bins)
    sums = np.bincount(which[ok], weights=dz2[ok], minlength=n_bins)
    hsum = np.bincount(which[ok], weights=h[ok], minlength=n_bins)
    has = counts > 0
    return EmpiricalVariogram(
        lag_m=hsum[has] / counts[has],
        gamma_m2=0.5 * sums[has] / counts[has],
        pairs=counts[has].astype(np.int64),
    )


def fit_variogram(
    emp: EmpiricalVariogram,
    *,
    min_range_m: float,
    max_range_m: float,
    nugget_lag_m: float = 0.5,
    min_nugget_m2: float = 1e-6,
) -> Variogram:
    """Nugget from the shortest lags, then sill and range by weighted least squares.

    The nugget is the semivariance of soundings less than ``nugget_lag_m`` apart
    (consecutive pings): at a few decimetres the bed itself barely changes, so what
    remains is sounder and positioning noise. A free fit would trade the nugget
    against the structure, because a river bed is far smoother along the channel
    than across it and one isotropic model cannot match both. Given the range, the
    sill is linear; ranges are searched on a geometric grid. Weights favour short
    lags (pairs / lag), where local kriging draws its neighbours.
    """
    if len(emp.lag_m) < 3:
        raise NoSoundingsError(
            f"too few soundings to fit a variogram: {len(emp.lag_m)} lag bins populated, need 3"
        )
    short = emp.lag_m < nugget_lag_m
    if short.any() and emp.pairs[short].sum() >= 30:
        nugget = float(np.average(emp.gamma_m2[short], weights=emp.pairs[short]))
        lag, gam, pairs = emp.lag_m[~short], emp.gamma_m2[~short], emp.pairs[~short]
    else:
        nugget = None
        lag, gam, pairs = emp.lag_m, emp.gamma_m2, emp.pairs
    w = np.sqrt(pairs / np.maximum(lag, 1e-3))
    best: tuple[float, Variogram] | None = None
    for range_m in np.geomspace(min_range_m, max_range_m, 60):
        struct = 1.0 - matern52(lag / range_m)
        if nugget is not None:
            sw = struct * w
            sill = max(float(sw @ ((gam - nugget) * w)) / float(sw @ sw), 0.0)
            coef = np.array([nugget, sill])
        else:
            basis = np.column_stack([np.ones_like(lag), struct])
            coef = _nnls2(basis * w[:, None], gam * w)
        model = coef[0] + coef[1] * struct
        sse = float(np.sum((w * (model - gam)) ** 2))
        if coef[1] <= 0:
            continue
        cand = Variogram(max(float(coef[0]), min_nugget_m2), float(coef[1]), float(range_m))
        if best is None or sse < best[0]:
            best = (sse, cand)
    if best is None:
        raise NoSoundingsError("the soundings show no spatial structure: variogram sill fitted as 0")
    return best[1]


def _nnls2(a: FloatArray, b: FloatArray) -> FloatArray:
    """Non-negative least squares for two unknowns (try the full fit, then each alone)."""
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    if np.all(coef >= 0):
        return np.asarray(coef, float)
    cands = []
    for j in range(2):
        col = a[:, j]
        c = max(float(col @ b) / float(col @ col), 0.0)
        full = np.zeros(2)
        full[j] = c
        cands.append((float(np.sum((a @ full - b) ** 2)), full))
    return min(cands, key=lambda t: t[0])[1]


@dataclass(frozen=True, slots=True)
class Bins:
    """Soundings averaged per cell: position, mean depth and count."""

    x: FloatArray
    y: FloatArray
    z: FloatArray
    count: FloatArray
    pass_id: IntArray  # stretch of track (PASS_M long) the bin's first sounding is on


def bin_soundings(x: FloatArray, y: FloatArray, z: FloatArray, bin_m: float,
                  origin: tuple[float, float] | None = None) -> Bins:
    """Average soundings (in acquisition order) per ``bin_m`` cell.

    The cells start at ``origin`` (default: the soundings' own minimum); a tiled map
    (``missions.season``) gives every tile the same origin, so a bin is the same
    soundings whichever tile holds it.
    """
    if bin_m <= 0:
        raise SurveyInputError(f"bin size must be positive, got {bin_m} m")
    along = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    passes = (along // PASS_M).astype(np.int64)
    ox, oy = (float(x.min()), float(y.min())) if origin is None else origin
    ix = np.floor((x - ox) / bin_m).astype(np.int64)
    iy = np.floor((y - oy) / bin_m).astype(np.int64)
    ix -= ix.min()
    iy -= iy.min()
    key = ix * (int(iy.max()) + 1) + iy
    _, first, inv, count = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    c = count.astype(float)
    return Bins(
        x=np.bincount(inv, weights=x) / c,
        y=np.bincount(inv, weights=y) / c,
        z=np.bincount(inv, weights=z) / c,
        count=c,
        pass_id=passes[first],
    )


def krige(
    bins: Bins,
    xq: FloatArray,
    yq: FloatArray,
    vario: Variogram,
    *,
    k: int = 32,
    linear_drift: bool = False,
    exclude_pass: IntArray | None = None,
    chunk: int = 2048,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ordinary kriging of ``(xq, yq)`` from the ``k`` nearest bins.

    With ``linear_drift`` the local mean is a plane instead of a constant
    (universal kriging): better where the bed slopes steadily, such as towards a
    bank beyond the outermost line. ``exclude_pass`` (one per query) ignores the
    bins of that stretch of track: cross-validation predicts a bin from the
    *other* lines, as the map does between lines.

    Returns ``(depth_m, sigma_m, nearest_m)``: the estimate, its standard deviation
    (of the bed, not of a sounding) and the distance to the nearest bin.
    """
    from scipy.spatial import cKDTree

    n = len(bins.z)
    if n == 0:
        raise NoSoundingsError("no valid soundings to grid")
    k = min(k, n)
    tree = cKDTree(np.column_stack([bins.x, bins.y]))
    m = len(xq)
    depth = np.empty(m)
    sigma = np.empty(m)
    nearest = np.empty(m)
    noise = vario.nugget_m2 / bins.count
    c0 = vario.sill_m2
    p = 3 if linear_drift else 1
    for start in range(0, m, chunk):
        stop = min(start + chunk, m)
        q = np.column_stack([xq[start:stop], yq[start:stop]])
        excl = None if exclude_pass is None else exclude_pass[start:stop]
        # A left-out stretch holds PASS_M / bin bins: search past them.
        k_search = min(n, 4 * k + (int(PASS_M) if excl is not None else 0))
        dist, nb = _quadrant_neighbours(tree, bins, q, k, k_search, excl)
        b = stop - start
        px, py = bins.x[nb], bins.y[nb]
        dij = np.hypot(px[:, :, None] - px[:, None, :], py[:, :, None] - py[:, None, :])
        a = np.zeros((b, k + p, k + p))
        a[:, :k, :k] = vario.covariance(dij)
        diag = np.arange(k)
        # Noise of each bin's mean, plus a jitter that keeps coincident bins solvable.
        a[:, diag, diag] += noise[nb] + 1e-9 * c0
        a[:, :k, k] = 1.0
        a[:, k, :k] = 1.0
        if linear_drift:
            # Coordinates relative to the node, scaled to ~1 for conditioning.
            scale = np.maximum(dist[:, -1:], 1e-6)
            fx = (px - q[:, 0:1]) / scale
            fy = (py - q[:, 1:2]) / scale
            a[:, :k, k + 1] = fx
            a[:, k + 1, :k] = fx
            a[:, :k, k + 2] = fy
            a[:, k + 2, :k] = fy
        rhs = np.zeros((b, k + p))
        rhs[:, :k] = vario.covariance(dist)
        rhs[:, k] = 1.0  # the drift at the node: constant 1, relative x = y = 0
        sol = np.linalg.solve(a, rhs[:, :, None])[:, :, 0]
        w, mu = sol[:, :k], sol[:, k]
        depth[start:stop] = np.einsum("bk,bk->b", w, bins.z[nb])
        var = c0 - np.einsum("bk,bk->b", w, rhs[:, :k]) - mu
        sigma[start:stop] = np.sqrt(np.maximum(var, 0.0))
        nearest[start:stop] = dist[:, 0]
        if progress is not None:
            progress(stop, m)
    return depth, sigma, nearest


def _quadrant_neighbours(
    tree: object,
    bins: Bins,
    q: FloatArray,
    k: int,
    k_search: int,
    exclude_pass: IntArray | None = None,
) -> tuple[FloatArray, IntArray]:
    """The ``k`` nearest bins with at most ``k/4`` from each quadrant around the node.

    Survey lines put hundreds of soundings along the nearest line before the next
    line is reached; plain nearest neighbours would krige between lines from one
    side only. The quadrant rule (the classic kriging "sector search") takes data
    from both sides; quadrants short of data are topped up with the next nearest.
    """
    dist, nb = tree.query(q, k=k_search)  # type: ignore[attr-defined]
    if k_search == 1:
        dist, nb = dist[:, None], nb[:, None]
    dist = np.asarray(dist, float)
    nb = np.asarray(nb, np.int64)
    if k_search == k and exclude_pass is None:
        return dist, nb
    usable = np.ones(dist.shape, bool) if exclude_pass is None else bins.pass_id[nb] != exclude_pass[:, None]
    dx = bins.x[nb] - q[:, 0:1]
    dy = bins.y[nb] - q[:, 1:2]
    quad = (dx >= 0).astype(np.int64) + 2 * (dy >= 0).astype(np.int64)
    onehot = (quad[:, :, None] == np.arange(4)[None, None, :]) & usable[:, :, None]
    rank = np.take_along_axis(np.cumsum(onehot, axis=1), quad[:, :, None], axis=2)[:, :, 0]
    take = usable & (rank <= max(k // 4, 1))
    # Candidates are in distance order: quadrant picks first, then the other usable
    # ones, excluded ones last (stable sort keeps distance order within each).
    tier = np.where(take, 0, np.where(usable, 1, 2))
    order = np.argsort(tier, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(dist, order, axis=1), np.take_along_axis(nb, order, axis=1)


def calibrate_sigma(
    bins: Bins,
    vario: Variogram,
    *,
    k: int,
    n_test: int = 400,
    seed: int = 0,
) -> float:
    """Scale for the kriging sigma that makes ±1.96 sigma hold 95 % in cross-validation.

    Leave-one-line-out: a random sample of bins is predicted with the whole
    stretch of track it lies on (``PASS_M``) left out, so from the neighbouring
    lines, as the map is between lines. The variogram is isotropic while a river
    bed is smooth along the channel and steep across it, so the model's sigma
    alone is off by a factor; this puts it back on the errors actually made.
    """
    n_pass = len(np.unique(bins.pass_id))
    if len(bins.z) < 4 * k or n_pass < 3:
        return 1.0
    rng = np.random.default_rng(seed)
    test = rng.choice(len(bins.z), size=min(n_test, len(bins.z) // 4), replace=False)
    d, s, _ = krige(bins, bins.x[test], bins.y[test], vario, k=k, exclude_pass=bins.pass_id[test])
    total = np.sqrt(s**2 + vario.nugget_m2 / bins.count[test])
    z = np.abs(bins.z[test] - d) / np.maximum(total, 1e-9)
    return float(np.clip(np.quantile(z, 0.95) / 1.96, 0.25, 4.0))


def fit_model_variogram(x: FloatArray, y: FloatArray, z: FloatArray, bin_m: float, *,
                        seed: int = 0) -> Variogram:
    """The variogram :func:`grid_depth` fits to soundings in acquisition order."""
    extent = float(np.hypot(np.ptp(x), np.ptp(y)))
    max_lag = float(np.clip(extent / 3.0, 10.0 * bin_m, 150.0))
    emp = empirical_variogram(x, y, z, max_lag_m=max_lag, seed=seed)
    return fit_variogram(emp, min_range_m=bin_m, max_range_m=2.0 * max_lag)


def fit_model(x: FloatArray, y: FloatArray, z: FloatArray, *, bin_m: float = DEFAULT_BIN_M,
              k: int = 32, seed: int = 0) -> tuple[Variogram, float]:
    """The model of a map, as :func:`grid_depth` fits it: variogram and sigma scale."""
    if len(z) < 10:
        raise NoSoundingsError(f"need at least 10 valid soundings to grid, got {len(z)}")
    vario = fit_model_variogram(x, y, z, bin_m, seed=seed)
    return vario, calibrate_sigma(bin_soundings(x, y, z, bin_m), vario, k=k, seed=seed)


@dataclass(frozen=True, slots=True)
class GridSpec:
    """A north-up raster in local metres: cell centres at ``x0 + i*res``, ``y0 - j*res``.

    Row 0 is the northern edge (image order), as GeoTIFF and PNG expect.
    """

    x0_m: float
    y0_m: float
    resolution_m: float
    nx: int
    ny: int

    @classmethod
    def covering(cls, minx: float, miny: float, maxx: float, maxy: float, res: float) -> GridSpec:
        if res <= 0:
            raise SurveyInputError(f"--resolution must be positive, got {res} m")
        nx = int(np.ceil((maxx - minx) / res)) + 1
        ny = int(np.ceil((maxy - miny) / res)) + 1
        return cls(float(minx), float(miny + (ny - 1) * res), float(res), nx, ny)

    def centres(self) -> tuple[FloatArray, FloatArray]:
        xs = self.x0_m + self.resolution_m * np.arange(self.nx)
        ys = self.y0_m - self.resolution_m * np.arange(self.ny)
        gx, gy = np.meshgrid(xs, ys)
        return gx, gy


@dataclass(frozen=True, slots=True)
class DepthGrid:
    """Depth and its standard deviation on a grid; NaN where not estimated."""

    spec: GridSpec
    depth_m: FloatArray
    sigma_m: FloatArray
    variogram: Variogram
    n_soundings: int
    n_bins: int
    sigma_scale: float = 1.0  # cross-validated factor already applied to sigma_m


def grid_depth(
    x: FloatArray,
    y: FloatArray,
    z: FloatArray,
    spec: GridSpec,
    mask: npt.NDArray[np.bool_],
    *,
    bin_m: float | None = None,
    k: int = 32,
    max_distance_m: float = 20.0,
    calibrate: bool = True,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    variogram: Variogram | None = None,
    sigma_scale: float | None = None,
    bin_origin: tuple[float, float] | None = None,
) -> DepthGrid:
    """Grid soundings (local metres, acquisition order) onto ``spec`` where ``mask`` is set.

    Nodes farther than ``max_distance_m`` from any sounding are left NaN: beyond
    the data the map would only show the prior. Depths are clamped at 0 (the
    surface). With ``calibrate`` the sigma is scaled by :func:`calibrate_sigma`.
    ``progress(done, total)`` is called as the nodes are kriged.

    A tile of a larger map (``missions.season``) passes the map's ``variogram``,
    ``sigma_scale`` and ``bin_origin``, fitted once (:func:`fit_model`), so every tile
    kriges with the same model and bins as the whole would.
    """
    x, y, z = (np.asarray(v, float) for v in (x, y, z))
    bin_m = bin_m if bin_m is not None else DEFAULT_BIN_M
    if variogram is None:
        if len(z) < 10:
            raise NoSoundingsError(f"need at least 10 valid soundings to grid, got {len(z)}")
        vario = fit_model_variogram(x, y, z, bin_m, seed=seed)
    else:
        vario = variogram
        if len(z) == 0:
            raise NoSoundingsError("no valid soundings to grid")
    bins = bin_soundings(x, y, z, bin_m, bin_origin)
    gx, gy = spec.centres()
    sel = np.flatnonzero(mask.ravel())
    depth = np.full(spec.nx * spec.ny, np.nan)
    sigma = np.full(spec.nx * spec.ny, np.nan)
    scale = 1.0
    if len(sel):
        d, s, near = krige(bins, gx.ravel()[sel], gy.ravel()[sel], vario, k=k, progress=progress)
        far = near > max_distance_m
        if sigma_scale is not None:
            scale = sigma_scale
        elif calibrate:
            scale = calibrate_sigma(bins, vario, k=k, seed=seed)
        d[far] = np.nan
        s[far] = np.nan
        # Every node is water, so the bed is below the surface: kriging's
        # extrapolation past the outermost line towards a shoaling bank can dip
        # below zero (seen: -0.59 m), which no chart should show.
        np.maximum(d, 0.0, out=d, where=~np.isnan(d))
        depth[sel] = d
        sigma[sel] = s * scale
    return DepthGrid(
        spec=spec,
        depth_m=depth.reshape(spec.ny, spec.nx),
        sigma_m=sigma.reshape(spec.ny, spec.nx),
        variogram=vario,
        n_soundings=len(z),
        n_bins=len(bins.z),
        sigma_scale=scale,
    )
