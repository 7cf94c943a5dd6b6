"""Issue 28: maps the fuzz test found, within the map limits, that made ``riverine plan`` run unbounded.

* ``polar_sliver_voronoi_hang.geojson`` (hypothesis, seed 7): a valid lon, lat triangle
  at 89.3-90° N spanning 270° of longitude. In metres it folds over itself; its 21,000
  outline samples kept GEOS's Voronoi diagram busy for minutes, and past that the planner
  used 4.8 GB and ended in a GEOS "side location conflict" traceback. Now refused (exit 2).
* ``wedge_100km_voronoi_slow.geojson``: a valid 100 km x 6 km wedge (typically 2.9 km
  wide, 8,200 samples), 11 s in the old Voronoi step before the planner's budget refused
  it. The centreline is now the dual of the Delaunay triangulation (O(n log n)).

Speed is not asserted here (the machine is shared; ``benchmarks/map_bounds.py --fuzz``
prints the worst time and memory); the caps below only turn a hang into a failure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPoint

from missions.errors import MissionsError

DATA = Path(__file__).parent / "data"
MAPS = DATA / "maps"
RIVERS = DATA / "rivers"
SHARED = sorted(p for p in RIVERS.glob("*.geojson"))


@pytest.mark.timeout(90)
def test_polar_sliver_is_refused_naming_file_and_fold(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from onboard.cli.main import main

    src = MAPS / "polar_sliver_voronoi_hang.geojson"
    out = tmp_path / "p.plan"
    code = main(["plan", str(src), "--pattern", "lcover", "--spacing", "20", "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(src) in err and "crosses itself" in err and "near (" in err, err
    assert not out.exists()


@pytest.mark.timeout(90)
def test_polar_sliver_is_a_map_error_from_load_map() -> None:
    from missions.river.maps import load_map

    src = MAPS / "polar_sliver_voronoi_hang.geojson"
    with pytest.raises(MissionsError) as err:
        load_map(src)
    assert err.value.exit_code == 2 and str(src) in str(err.value)


@pytest.mark.timeout(90)
def test_wedge_centreline_runs_apex_to_base() -> None:
    """The wedge loads; its medial axis (the three angle bisectors) ends at the apex and a base corner."""
    from missions.river.maps import load_map

    m = load_map(MAPS / "wedge_100km_voronoi_slow.geojson")
    assert m.endpoints_from == "medial-axis"
    ends = sorted([m.start_lonlat, m.end_lonlat])
    (base_lon, base_lat), (apex_lon, apex_lat) = ends
    assert base_lon == pytest.approx(8.0, abs=0.002)
    assert min(abs(base_lat - 49.0), abs(base_lat - 49.0539)) < 0.002
    assert apex_lon == pytest.approx(8.0 + 100_000 / (111_320 * np.cos(np.radians(49))), abs=0.02)
    assert apex_lat == pytest.approx(49.027, abs=0.01)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("river", SHARED, ids=[p.stem for p in SHARED])
def test_voronoi_edges_inside_the_water_are_geos_s(river: Path) -> None:
    """On the real rivers the Delaunay dual keeps exactly GEOS's interior Voronoi edges (at 0.1 mm)."""
    from missions.river.maps import load_map
    from missions.river.medial import medial_spacing_m, voronoi_edges

    poly = load_map(river).water_local
    pts = shapely.get_coordinates(shapely.segmentize(poly, medial_spacing_m(poly)).boundary)
    pts = np.unique(np.round(pts, 3), axis=0)
    shapely.prepare(poly)

    def inside(lines: np.ndarray) -> set[tuple[float, ...]]:
        lines = lines[shapely.contains_properly(poly, lines)]
        c = np.round(shapely.get_coordinates(lines).reshape(-1, 2, 2), 4)
        flip = (c[:, 0, 0] > c[:, 1, 0]) | ((c[:, 0, 0] == c[:, 1, 0]) & (c[:, 0, 1] > c[:, 1, 1]))
        c[flip] = c[flip][:, ::-1]
        return {tuple(r) for r in c.reshape(-1, 4).tolist()}

    geos = inside(np.asarray(shapely.get_parts(shapely.voronoi_polygons(MultiPoint(pts), only_edges=True))))
    ours = inside(voronoi_edges(pts))
    assert len(geos) > 500
    assert ours == geos


def test_voronoi_edges_of_a_square_meet_in_its_centre() -> None:
    from missions.river.medial import voronoi_edges

    pts = np.asarray([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0 + 1e-9]])
    lines = voronoi_edges(pts)
    ends = np.round(shapely.get_coordinates(lines), 6)
    assert len(lines) >= 3 and np.all(np.isfinite(ends))
    assert np.all(np.abs(ends - 1.0) <= 1.0 + 1e-6)  # every finite edge lies in the square
