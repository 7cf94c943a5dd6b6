"""Loading maps: polygons, grids with world files, GeoTIFFs, and the bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, TiffImagePlugin

from missions.errors import MapError
from missions.river.maps import load_map

DATA = Path(__file__).parent / "data" / "rivers"


def test_geojson_river_has_local_frame_and_shared_endpoints() -> None:
    m = load_map(DATA / "roanoke_river_va.geojson")
    assert m.provenance.kind == "polygon" and len(m.provenance.sha256) == 64
    assert "public domain" in (m.provenance.attribution or "")
    assert abs(m.water_local.area / 1e6 - 1.0338) < 0.01
    assert len(m.water_local.interiors) == 11
    assert m.endpoints_from == "properties"
    assert m.start_lonlat == pytest.approx((-80.086859, 37.283044))
    x, y = m.start_local
    assert m.water_local.distance(__import__("shapely").Point(x, y)) < 30


def test_grid_with_world_file_matches_polygon() -> None:
    grid = load_map(DATA / "neckar_heidelberg_de_2m.png")
    poly = load_map(DATA / "neckar_heidelberg_de.geojson")
    assert grid.provenance.kind == "grid" and grid.provenance.crs.endswith("32632")
    a = poly.projection.geometry_to_local(grid.water_wgs84)
    # Rasterised at 2 m: the areas agree to a few per cent and the shapes overlap.
    assert abs(a.area - poly.water_local.area) / poly.water_local.area < 0.03
    assert a.intersection(poly.water_local).area / poly.water_local.area > 0.97
    # No properties: the default ends come from the medial axis, v_s is the western end.
    assert grid.endpoints_from == "medial-axis"
    assert grid.start_lonlat[0] < grid.end_lonlat[0]


def _strip_png(tmp: Path, name: str = "strip.png") -> Path:
    img = np.zeros((40, 200), np.uint8)
    img[10:30, 5:195] = 255
    img[2, 2] = 255  # a speck
    p = tmp / name
    Image.fromarray(img).save(p)
    return p


def test_grid_needs_georeference_and_crs(tmp_path: Path) -> None:
    p = _strip_png(tmp_path)
    with pytest.raises(MapError, match=r"strip.png: georeference: .*strip.pgw"):
        load_map(p)
    p.with_suffix(".pgw").write_text("2\n0\n0\n-2\n500000\n4100000\n")
    with pytest.raises(MapError, match=r"strip.png: crs: missing") as info:
        load_map(p)
    assert info.value.exit_code == 2
    with pytest.raises(MapError, match=r"crs \(--crs\): not a CRS: 'EPSG:99999999'"):
        load_map(p, crs="EPSG:99999999")
    m = load_map(p, crs="EPSG:32617")
    assert abs(m.water_local.area - 190 * 20 * 4) / (190 * 20 * 4) < 0.05
    assert any("speck" in n for n in m.warnings)
    # Polarity: black water turns the strip into land and the frame into water.
    inv = load_map(p, crs="EPSG:32617", polarity="black")
    assert inv.water_local.area > m.water_local.area


def test_geotiff_tags_georeference(tmp_path: Path) -> None:
    img = np.zeros((40, 200), np.uint8)
    img[10:30, 5:195] = 255
    ifd = TiffImagePlugin.ImageFileDirectory_v2()
    ifd[33550] = (2.0, 2.0, 0.0)
    ifd.tagtype[33550] = 12
    ifd[33922] = (0.0, 0.0, 0.0, 500000.0, 4100000.0, 0.0)
    ifd.tagtype[33922] = 12
    ifd[34735] = (1, 1, 0, 2, 1025, 0, 1, 1, 3072, 0, 1, 32617)
    ifd.tagtype[34735] = 3
    p = tmp_path / "strip.tif"
    Image.fromarray(img).save(p, tiffinfo=ifd)
    m = load_map(p)
    assert m.provenance.crs == "EPSG:32617"
    assert abs(m.water_local.area - 190 * 20 * 4) / (190 * 20 * 4) < 0.05
    lon, lat = m.water_wgs84.centroid.coords[0]
    assert -81.5 < lon < -80.5 and 36.9 < lat < 37.2  # UTM 17N, 500 km E, 4100 km N


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"type": "FeatureCollection", "features": []}, "features"),
        ({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}}, "geometry.type"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [0, 0], [0, 0], [0, 0]]]}, "geometry"),
        ({"type": "Polygon", "coordinates": [[[500000, 0], [500100, 0], [500100, 10], [500000, 0]]]}, "geometry.coordinates"),
    ],
)
def test_bad_geojson_names_field(tmp_path: Path, doc: dict[str, object], field: str) -> None:
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    with pytest.raises(MapError) as info:
        load_map(p)
    assert str(info.value).startswith(f"{p}: {field}")
    assert info.value.exit_code == 2


def test_self_intersecting_polygon_is_repaired_with_warning(tmp_path: Path) -> None:
    bowtie = [[0, 0], [0.01, 0.001], [0.01, 0], [0, 0.001], [0, 0]]
    p = tmp_path / "bow.geojson"
    p.write_text(json.dumps({"type": "Polygon", "coordinates": [bowtie]}))
    # Named for what it is, with where (issue 28), not as "2 disconnected water bodies".
    with pytest.raises(MapError, match=r"self-intersecting: its outline crosses itself at lon, lat 0\.005 0\.0005"):
        load_map(p)
    m = load_map(p, start=(0.001, 0.0005))
    assert any("repaired invalid geometry (Self-intersection" in n for n in m.warnings)


def test_start_far_from_water(tmp_path: Path) -> None:
    with pytest.raises(MapError, match=r"start: \(-80\.000000, 37\.000000\) is outside the water, \d+ m"):
        load_map(DATA / "roanoke_river_va.geojson", start=(-80.0, 37.0))


def test_missing_file() -> None:
    with pytest.raises(MapError, match="nope.geojson: file: does not exist"):
        load_map("nope.geojson")
