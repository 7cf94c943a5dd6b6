"""The router's fast segment-legality test answers exactly as ``shapely.covers``.

Routing round land tests hundreds of thousands of visibility-graph segments; the
router screens them with sample points against a region a hair larger than the
legal one before calling ``covers``. Plans must not change, so on a real river's
legal region (the Vistula at Warsaw less a 3 m margin: 54 islands, two parts) every
answer must be the exact one, on random segments and on the awkward ones: along a
bank's edge, through a vertex, ending on the bank, inside an island, across one.
Real geometry throughout (the shared map, shapely); no mocks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from missions.planner.routing import _Visibility
from missions.river.geo import FloatArray
from missions.river.maps import load_map

MAP = Path(__file__).parent / "data" / "rivers" / "vistula_warsaw_pl.geojson"


@pytest.fixture(scope="module")
def legal() -> shapely.Geometry:
    return load_map(MAP).water_local.buffer(-3.0)


def _agree(vis: _Visibility, legal: shapely.Geometry, p: FloatArray, q: FloatArray) -> np.ndarray:
    got = vis.covers(p, q)
    want = shapely.covers(legal, shapely.linestrings(np.stack([np.broadcast_to(p, q.shape), q], axis=1)))
    bad = np.nonzero(got != want)[0]
    assert len(bad) == 0, f"differs from shapely.covers from {p.tolist()} to {q[bad[:5]].tolist()}"
    return np.asarray(want, bool)


def _rings(legal: shapely.Geometry) -> list[FloatArray]:
    return [shapely.get_coordinates(r)[:-1] for r in shapely.get_rings(shapely.get_parts(legal))]


@pytest.mark.timeout(120)
def test_random_segments_from_the_banks_and_the_water(legal: shapely.Geometry) -> None:
    vis = _Visibility(legal)
    rng = np.random.default_rng(14)
    x0, y0, x1, y1 = legal.bounds
    bank = shapely.get_coordinates(shapely.segmentize(shapely.get_rings(shapely.get_parts(legal)), 25.0))
    answers = []
    for k in range(300):
        # From a bank point nudged in or out, or from anywhere in the bounds.
        if k % 3:
            p = bank[rng.integers(len(bank))] + rng.normal(0.0, 1.0, 2)
        else:
            p = np.asarray([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        scale = (5.0, 50.0, 500.0)[k % 3]
        q = np.vstack([p + rng.normal(0.0, scale, (40, 2)), bank[rng.integers(len(bank), size=20)]])
        answers.append(_agree(vis, legal, p, q))
    both = np.concatenate(answers)
    assert both.sum() > 500 and (~both).sum() > 500  # legal and illegal segments in numbers


@pytest.mark.timeout(120)
def test_segments_along_through_and_onto_the_banks(legal: shapely.Geometry) -> None:
    vis = _Visibility(legal)
    rng = np.random.default_rng(7)
    along = []
    for ring in _rings(legal):
        picks = rng.choice(len(ring), size=min(len(ring), 15), replace=False)
        for i in picks:
            a, b = ring[i], ring[(i + 1) % len(ring)]
            c = ring[(i + 2) % len(ring)]
            mid = (a + b) / 2.0
            inward = mid + 0.5 * np.asarray([a[1] - b[1], b[0] - a[0]]) / max(float(np.hypot(*(b - a))), 1e-9)
            outward = 2.0 * mid - inward
            # Along an edge (both ways, and half of it), across a corner (vertex to
            # vertex), through a vertex and beyond, onto the bank from either side.
            along.append(_agree(vis, legal, a, np.asarray([b, mid, c, 2.0 * b - a, inward, outward])))
            along.append(_agree(vis, legal, b, np.asarray([a, mid])))
            along.append(_agree(vis, legal, inward, np.asarray([a, b, mid, outward, 2.0 * a - inward])))
    both = np.concatenate(along)
    assert both.any() and not both.all()


@pytest.mark.timeout(120)
def test_segments_inside_and_across_islands(legal: shapely.Geometry) -> None:
    vis = _Visibility(legal)
    holes = [np.asarray(h.coords)[:-1] for part in shapely.get_parts(legal) for h in part.interiors]
    assert len(holes) > 20
    across = []
    for ring in holes:
        c = np.asarray(shapely.Polygon(ring).representative_point().coords[0])
        far = c + 3.0 * (ring - c)  # beyond the island's bank, on the far side of it
        # Within an island: not legal; from its bank across it; from the water round it across it.
        assert not _agree(vis, legal, c, ring[:8]).any()
        across.append(_agree(vis, legal, ring[0], ring[1:]))
        across.append(_agree(vis, legal, far[0], far[len(far) // 2 :]))
    assert np.concatenate(across).any()
