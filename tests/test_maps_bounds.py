"""Monster maps are bounded up front (issue 16): simplified at the map's resolution or refused.

The speed and memory target (a 1,000,000-vertex river plans in <= 30 s, <= 1.5 GB)
is measured by ``benchmarks/map_bounds.py``; here the behaviour is checked on a
smaller densified case.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, mapping, shape

from missions.errors import MapError
from missions.river.maps import MAX_VERTICES, load_map
from onboard.cli.main import main

DATA = Path(__file__).parent / "data" / "rivers"
pytestmark = pytest.mark.timeout(120)


def _feature(path: Path) -> dict:  # type: ignore[type-arg]
    doc = json.loads(path.read_text())
    return doc["features"][0] if doc.get("type") == "FeatureCollection" else doc  # type: ignore[no-any-return]


def test_a_densified_river_loads_as_its_own_shape(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    feat = _feature(DATA / "rhine_ketsch_mannheim_de.geojson")
    river = shape(feat["geometry"])
    dense = shapely.segmentize(river, river.boundary.length / 200_000)  # collinear points only
    n_dense = int(shapely.get_num_coordinates(dense))
    assert n_dense > 150_000
    p = tmp_path / "dense.geojson"
    p.write_text(json.dumps({"type": "Feature", "properties": feat["properties"], "geometry": mapping(dense)}))
    m = load_map(p)
    n = int(shapely.get_num_coordinates(m.water_wgs84))
    assert n <= shapely.get_num_coordinates(river), f"{n} vertices kept of {n_dense}"
    assert m.water_wgs84.symmetric_difference(river).area / river.area < 1e-4, "the same water"
    assert any("simplified at 0.5 m" in w and f"{n_dense:,}" in w for w in m.warnings)
    # And it plans, the geofence holding the simplified outline.
    out = tmp_path / "dense.plan"
    assert main(["plan", str(p), "--pattern", "lcover", "--spacing", "20", "-o", str(out)]) == 0
    fence = json.loads(out.read_text())["geoFence"]["polygons"][0]["polygon"]
    assert len(fence) <= shapely.get_num_coordinates(river)


def test_a_map_too_detailed_even_simplified_is_refused_naming_the_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A lake with a rough shore: every vertex is real detail (metres), none collinear.
    rng = np.random.default_rng(7)
    n = MAX_VERTICES + 20_000
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 40_000.0 + rng.uniform(-4.0, 4.0, n)  # a vertex every 2 m, each metres off the last
    lon = 8.5 + r * np.cos(a) / (111_320.0 * np.cos(np.radians(49.4)))
    lat = 49.4 + r * np.sin(a) / 111_320.0
    lake = Polygon(np.column_stack([lon, lat]))
    p = tmp_path / "rough.geojson"
    p.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": mapping(lake)}))
    with pytest.raises(MapError, match=r"rough.geojson: geometry: 120,00\d vertices \(1\d\d,\d\d\d after simplifying"):
        load_map(p)
    assert main(["plan", str(p), "--pattern", "lcover", "--spacing", "20", "-o", str(tmp_path / "x.plan")]) == 2
    err = capsys.readouterr().err
    assert "vertices" in err and f"at most {MAX_VERTICES:,}" in err
    assert not (tmp_path / "x.plan").exists()
