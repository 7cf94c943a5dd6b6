"""Quality control a surveyor does: spikes along track, and crossline agreement.

**Spikes** (Hampel filter: a moving median with the median absolute deviation, MAD,
as a robust σ): each sounding is compared with the median of the ``window``
soundings centred on it within its own file and track piece; it is rejected when

    |z - median| > k · max(1.4826 · MAD, floor)

``k`` = 3.5 (Hampel's and Iglewicz & Hoaglin's usual limit), ``floor`` = 0.05 m so a
perfectly flat, quiet bed does not turn its last centimetre of noise into spikes.
Rejected soundings are listed with the reason and kept in every output that shows
them (never dropped silently); the map is gridded without them.

**Crossings**: wherever two passes cross at more than 45° (a crossline over a main
line) soundings of the two passes within ``radius_m`` of each other and more than
``min_dt_s`` apart in time are paired; pairs within ``cluster_m`` form one crossing,
whose difference is the median of its pairs (later pass minus earlier). Reported:
count, mean, σ, the 95th percentile of |difference|, and the share within the TVU
allowed by the chosen S-44 order at the crossing's depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from missions.survey.s44 import ORDERS

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True, slots=True)
class Rejection:
    index: int
    t_ns: int
    value_m: float
    median_m: float
    reason: str


def spikes(
    z: FloatArray,
    piece: IntArray,
    *,
    window: int = 21,
    k: float = 3.5,
    floor_m: float = 0.05,
) -> tuple[BoolArray, FloatArray, FloatArray]:
    """(rejected, moving median, robust σ) per sounding; ``piece`` separates track pieces."""
    z = np.asarray(z, float)
    n = len(z)
    half = window // 2
    med = np.full(n, np.nan)
    sig = np.full(n, np.nan)
    if n == 0:
        return np.zeros(0, bool), med, sig
    cuts = np.flatnonzero(np.diff(piece) != 0) + 1
    from numpy.lib.stride_tricks import sliding_window_view

    for a, b in zip(np.r_[0, cuts], np.r_[cuts, n], strict=True):
        seg = z[a:b]
        m = len(seg)
        if m < 5:
            continue
        w = min(window, m if m % 2 else m - 1)
        h = w // 2
        padded = np.pad(seg, h, mode="reflect")
        win = sliding_window_view(padded, w)
        mm = np.median(win, axis=1)
        mad = np.median(np.abs(win - mm[:, None]), axis=1)
        med[a:b] = mm
        sig[a:b] = np.maximum(MAD_TO_SIGMA * mad, floor_m)
    del half
    rejected = np.abs(z - med) > k * sig
    rejected &= np.isfinite(med)
    return rejected, med, sig


def rejections(t_ns: IntArray, z: FloatArray, rejected: BoolArray, med: FloatArray, sig: FloatArray,
               k: float = 3.5) -> list[Rejection]:
    out = []
    for i in np.flatnonzero(rejected):
        dz = z[i] - med[i]
        out.append(Rejection(
            int(i), int(t_ns[i]), float(z[i]), float(med[i]),
            f"spike: {abs(dz):.2f} m {'above' if dz > 0 else 'below'} the moving median "
            f"({abs(dz) / sig[i]:.1f} robust sigma > {k:g})",
        ))
    return out


def track_direction(x: FloatArray, y: FloatArray, piece: IntArray, span: int = 5) -> FloatArray:
    """Direction of travel (radians, mod π) from ``span`` soundings either side."""
    n = len(x)
    i = np.arange(n)
    lo = np.maximum(i - span, 0)
    hi = np.minimum(i + span, n - 1)
    # stay inside the piece
    lo = np.where(piece[lo] == piece, lo, i)
    hi = np.where(piece[hi] == piece, hi, i)
    return np.mod(np.arctan2(y[hi] - y[lo], x[hi] - x[lo]), np.pi)


@dataclass(frozen=True, slots=True)
class Crossing:
    x: float
    y: float
    depth_m: float
    difference_m: float
    pairs: int
    allowed_m: float

    @property
    def within(self) -> bool:
        return abs(self.difference_m) <= self.allowed_m


def crossings(
    x: FloatArray,
    y: FloatArray,
    z: FloatArray,
    depth_m: FloatArray,
    t_ns: IntArray,
    piece: IntArray,
    *,
    order: str = "Special",
    radius_m: float = 1.0,
    min_dt_s: float = 20.0,
    min_angle_deg: float = 45.0,
    cluster_m: float = 5.0,
) -> list[Crossing]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(x) < 2:
        return []
    o = next(oo for oo in ORDERS if oo.name == order)
    tree = cKDTree(np.column_stack([x, y]))
    pairs = tree.query_pairs(radius_m, output_type="ndarray")
    if len(pairs) == 0:
        return []
    a, b = pairs[:, 0], pairs[:, 1]
    dt = np.abs(t_ns[a] - t_ns[b]) / 1e9
    ang = track_direction(x, y, piece)
    da = np.abs(ang[a] - ang[b])
    da = np.minimum(da, np.pi - da)
    keep = (dt > min_dt_s) & (da > np.radians(min_angle_deg))
    a, b = a[keep], b[keep]
    if len(a) == 0:
        return []
    swap = t_ns[a] > t_ns[b]
    a, b = np.where(swap, b, a), np.where(swap, a, b)  # a earlier
    diff = z[b] - z[a]
    mx = (x[a] + x[b]) / 2
    my = (y[a] + y[b]) / 2
    ct = cKDTree(np.column_stack([mx, my]))
    cp = ct.query_pairs(cluster_m, output_type="ndarray")
    m = len(mx)
    graph = coo_matrix((np.ones(len(cp)), (cp[:, 0], cp[:, 1])), shape=(m, m)) if len(cp) else coo_matrix((m, m))
    _, label = connected_components(graph, directed=False)
    out = []
    for lab in np.unique(label):
        sel = label == lab
        d = float(np.mean((depth_m[a[sel]] + depth_m[b[sel]]) / 2))
        out.append(Crossing(float(mx[sel].mean()), float(my[sel].mean()), d, float(np.median(diff[sel])),
                            int(sel.sum()), float(o.tvu_max(np.asarray(d)))))
    return out


def crossing_stats(cs: list[Crossing], order: str = "Special") -> dict[str, float | int | str | None]:
    if not cs:
        return {"crossings": 0, "order": order, "mean_m": None, "sigma_m": None, "abs_p95_m": None,
                "within_pct": None}
    d = np.asarray([c.difference_m for c in cs])
    return {
        "crossings": len(cs), "order": order,
        "mean_m": float(d.mean()), "sigma_m": float(d.std(ddof=1)) if len(d) > 1 else 0.0,
        "abs_p95_m": float(np.percentile(np.abs(d), 95)),
        "within_pct": float(np.mean([c.within for c in cs]) * 100.0),
    }
