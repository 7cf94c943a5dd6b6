"""Cross-sections find every bank crossing, in order, however many rays there are.

The frame's chords come from rays crossing the water's rings (``_crossings``), whose
candidate edges are looked up a batch of rays at a time. On a real river (the Vistula
at Warsaw, 59 islands) every ray's crossings must be the points where it meets the
rings, each once, sorted, also across batch boundaries. Real geometry (the shared
map, shapely's own intersections as the reference); no mocks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from missions.planner import frame
from missions.river.maps import load_map

MAP = Path(__file__).parent / "data" / "rivers" / "vistula_warsaw_pl.geojson"


@pytest.mark.timeout(120)
def test_every_ray_meets_the_banks_where_shapely_says() -> None:
    water = load_map(MAP).water_local
    rng = np.random.default_rng(3)
    n = 3 * frame.RAYS_PER_QUERY + 17  # several batches and a part one
    bank = shapely.get_coordinates(shapely.segmentize(water.boundary, 10.0))
    p0 = bank[rng.integers(len(bank), size=n)] + rng.normal(0.0, 100.0, (n, 2))  # near a bank
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    length = 800.0
    got = frame._crossings(water, p0, d, length)
    assert len(got) == n
    rings = shapely.MultiLineString([np.asarray(r.coords) for r in [water.exterior, *water.interiors]])
    rays = shapely.linestrings(np.stack([p0, p0 + length * d], axis=1))
    hits = 0
    for k in range(n):
        cut = shapely.intersection(rays[k], rings)
        pts = shapely.get_coordinates(cut)
        want = np.sort(np.hypot(*(pts - p0[k]).T))
        assert np.all(np.diff(got[k]) >= 0), f"ray {k}: not sorted"
        assert len(got[k]) == len(want), f"ray {k}: {len(got[k])} crossings, shapely finds {len(want)}"
        assert np.allclose(got[k], want, atol=1e-6), f"ray {k}"
        hits += len(want)
    assert hits > n  # most rays cross a bank or two
