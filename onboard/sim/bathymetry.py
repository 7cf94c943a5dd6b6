"""Synthetic, seeded river bathymetry over a water polygon.

``Bathymetry.from_map(path, seed).depth(x, y)`` is a pure function of local metric
coordinates (``missions.geo.LocalProjection.around`` the map's water polygon),
vectorised over numpy arrays, NaN outside the water. The simulator's sounder reads
it; the post-survey tool and the tests compare measured depth maps against it.

The model, with ``c`` the centrality (0 at a bank or island shore, 1 mid-channel,
from the exact distance to the shore over the local half-width):

- **thalweg and shoaling banks**: ``h = h_bank + (h_thalweg - h_bank) * (1 - (1 - c)**2)``;
  ``h_thalweg`` scales with the reach's median width (4 % of it, clamped to 2-8 m),
  ``h_bank`` = 0.3 m;
- **pools and riffles**: ``h *= 1 + 0.15 * sin(2 pi s / L + phi)`` along the river
  (``s`` = distance from the upstream end, ``L`` 300-600 m and ``phi`` from the seed);
- **a scour hole**: a Gaussian pit 3 m deeper, sigma max(8 m, 0.3 half-width), mid-channel;
- **a bar**: a Gaussian shoal removing 85 % of the depth, sigma max(15 m, 0.7
  half-width), off-centre (c about 0.5); depth never below 0.2 m in the water.

Feature positions and phases come from ``numpy.random.default_rng(seed)`` only, so
the same map and seed give the same river bed on every machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard.sim.river import River

FloatArray = npt.NDArray[np.float64]

MIN_DEPTH_M = 0.2
BANK_DEPTH_M = 0.3


@dataclass(frozen=True)
class Feature:
    """A Gaussian feature of the bed: ``amplitude_m`` > 0 deepens, < 0 shoals (relative)."""

    kind: str
    x: float
    y: float
    sigma_m: float
    amplitude: float


class Bathymetry:
    """Depth below the water surface (m, positive down) over a river's water area."""

    def __init__(self, river: River, seed: int = 0) -> None:
        self.river = river
        self.seed = seed
        f = river.field
        rng = np.random.default_rng(seed)
        wet_half = f.half_width_m[f.wet]
        median_width = 2.0 * float(np.median(wet_half)) if wet_half.size else 20.0
        self.thalweg_depth_m = float(min(8.0, max(2.0, 0.04 * median_width)))
        self.pool_length_m = float(rng.uniform(300.0, 600.0))
        self.pool_phase = float(rng.uniform(0.0, 2 * math.pi))
        cen = np.where(f.wet, f.dist_bank_m / f.half_width_m, 0.0)
        ii, jj = np.nonzero(f.wet)
        mid = np.nonzero(cen[ii, jj] > 0.8)[0]
        off = np.nonzero((cen[ii, jj] > 0.4) & (cen[ii, jj] < 0.6))[0]
        if mid.size == 0:
            mid = np.arange(ii.size)
        if off.size == 0:
            off = np.arange(ii.size)
        # Keep the features away from the cut ends, where a survey may not reach.
        along = f.along_m[ii, jj]
        lo, hi = np.percentile(along, [15, 85]) if along.size else (0.0, 0.0)
        mid_in = mid[(along[mid] >= lo) & (along[mid] <= hi)]
        off_in = off[(along[off] >= lo) & (along[off] <= hi)]
        mid = mid_in if mid_in.size else mid
        off = off_in if off_in.size else off
        feats: list[Feature] = []
        k = int(rng.choice(mid))
        hw = float(f.half_width_m[ii[k], jj[k]])
        feats.append(Feature("scour_hole", float(f.x0 + jj[k] * f.cell_m), float(f.y0 + ii[k] * f.cell_m),
                             max(8.0, 0.3 * hw), 3.0))
        k = int(rng.choice(off))
        hw = float(f.half_width_m[ii[k], jj[k]])
        feats.append(Feature("bar", float(f.x0 + jj[k] * f.cell_m), float(f.y0 + ii[k] * f.cell_m),
                             max(15.0, 0.7 * hw), -0.85))
        self.features: tuple[Feature, ...] = tuple(feats)

    @classmethod
    def from_map(cls, path: str | Path, seed: int = 0) -> Bathymetry:
        """The bathymetry the simulator uses for this map file and seed."""
        return cls(River.load(path), seed)

    def depth(self, x: Any, y: Any) -> FloatArray:
        """Depth (m) at local (x, y) metres; arrays broadcast; NaN outside the water."""
        xa, ya = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        f = self.river.field
        c = f.centrality(xa, ya)
        h = BANK_DEPTH_M + (self.thalweg_depth_m - BANK_DEPTH_M) * (1.0 - (1.0 - c) ** 2)
        s = f.sample(f.along_m, xa, ya)
        h = h * (1.0 + 0.15 * np.sin(2 * math.pi * np.nan_to_num(s) / self.pool_length_m + self.pool_phase))
        for ft in self.features:
            g = np.exp(-((xa - ft.x) ** 2 + (ya - ft.y) ** 2) / (2 * ft.sigma_m**2))
            if ft.amplitude > 0:
                h = h + ft.amplitude * g
            else:
                h = h * (1.0 + ft.amplitude * g)
        return np.where(np.isfinite(c), np.maximum(h, MIN_DEPTH_M), np.nan)

    def depth_lonlat(self, lon: Any, lat: Any) -> FloatArray:
        """Depth (m) at WGS84 positions."""
        x, y = self.river.proj.to_local(lon, lat)
        return self.depth(x, y)

    def describe(self) -> dict[str, Any]:
        """Parameters and feature positions (for docs, logs and the start-up line)."""
        out: dict[str, Any] = {"seed": self.seed, "thalweg_depth_m": round(self.thalweg_depth_m, 2),
                               "pool_length_m": round(self.pool_length_m, 1)}
        for ft in self.features:
            lon, lat = self.river.proj.to_wgs84(ft.x, ft.y)
            out[ft.kind] = {"lon": round(float(lon), 7), "lat": round(float(lat), 7),
                            "sigma_m": round(ft.sigma_m, 1)}
        return out
