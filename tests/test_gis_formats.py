"""Every GIS export opened with GDAL/OGR, the library QGIS, ArcGIS's readers and ogr2ogr use.

rasterio and pyogrio are test dependencies only: each wheel ships a real libgdal
(its XYZ, GTiff, CSV, GeoJSON, KML, Shapefile and GeoPackage drivers), so these
tests exercise GDAL itself rather than our idea of the formats. Conversions are
what ``ogr2ogr -f "ESRI Shapefile"`` / ``-f GPKG`` do: read a layer, write it
through the target driver, which refuses a layer of mixed geometry types.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import survey_flight as sf
from rivercrops import write_crop

from missions.plans.planfile import read_plan
from missions.survey.raster import read_geotiff
from onboard.cli.main import main

# KML carries description/timestamp fields that a Shapefile renames: not our concern here.
pytestmark = pytest.mark.filterwarnings("ignore:(Normalized|Field .* created as):RuntimeWarning")

pyogrio = pytest.importorskip("pyogrio")
rasterio = pytest.importorskip("rasterio")
pyogrio_raw = pytest.importorskip("pyogrio.raw")


def ogr_read(path: Path | str, **kw: Any) -> tuple[dict[str, Any], list[Any], dict[str, np.ndarray]]:
    """A layer through OGR: (meta, shapely geometries, {field: values})."""
    meta, _, geometry, fields = pyogrio_raw.read(path, **kw)
    meta["driver"] = pyogrio.read_info(path, **kw)["driver"]
    geoms = list(shapely.from_wkb(geometry)) if geometry is not None else []
    return meta, geoms, dict(zip(meta["fields"], fields, strict=True))


def ogr_convert(src: Path, dst: Path, driver: str, layer: str | None = None) -> Path:
    """``ogr2ogr -f DRIVER dst src [layer]`` (pyogrio has no ogr2ogr; the same read/write calls)."""
    meta, _, geometry, fields = pyogrio_raw.read(src, layer=layer)
    pyogrio_raw.write(
        dst, geometry, fields, meta["fields"], driver=driver,
        geometry_type=meta["geometry_type"], crs=meta["crs"], layer=layer,
    )
    return dst


# --- the depth grid -----------------------------------------------------------------


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp("grid")
    reach = sf.meander_reach(length_m=300.0)
    plan = sf.lines_plan(reach)
    log = sf.write_mcap(d / "run.mcap", reach, plan, sf.fly(reach, plan))
    assert main(["survey", "map", str(log), "-o", str(d / "depth.tif"), "--resolution", "3", "--json"]) == 0
    return d, {}


@pytest.mark.timeout(120)
def test_survey_map_xyz_opens_in_gdal_as_the_same_raster_as_the_geotiff(
    grid: tuple[Path, dict[str, Any]],
) -> None:
    d, _ = grid
    xyz = d / "depth.xyz"
    assert not xyz.read_text().startswith("#"), "a comment line makes GDAL refuse the file"
    truth, _ = read_geotiff(d / "depth.tif")
    with rasterio.open(d / "depth.tif") as tif:
        assert tif.driver == "GTiff" and tif.count == 2 and tif.crs.to_epsg() is not None
        tif_transform, epsg = tif.transform, tif.crs.to_epsg()
        np.testing.assert_allclose(tif.read(1), truth[0], equal_nan=True)
    with rasterio.open(xyz) as ds:
        assert ds.driver == "XYZ"
        assert ds.crs is not None and ds.crs.to_epsg() == epsg, "CRS from depth.xyz.aux.xml"
        assert ds.res == (3.0, 3.0)
        band = ds.read(1, masked=True)
        # GDAL's XYZ extent is the estimated nodes' bounding box: place it in the GeoTIFF.
        col0, row0 = ~tif_transform @ (ds.transform.c, ds.transform.f)
        col0, row0 = round(col0), round(row0)
        assert (col0, row0) == pytest.approx(~tif_transform @ (ds.transform.c, ds.transform.f), abs=1e-3)  # mm-rounded centres
        window = truth[0][row0:row0 + ds.height, col0:col0 + ds.width]
    est = np.isfinite(window)
    assert est.sum() == int(np.isfinite(truth[0]).sum()), "every estimated node in the XYZ"
    np.testing.assert_array_equal(~band.mask, est)
    np.testing.assert_allclose(band.data[est], window[est], atol=6e-4)


@pytest.mark.timeout(120)
def test_survey_map_csv_opens_in_ogr_with_its_crs_and_points(grid: tuple[Path, dict[str, Any]]) -> None:
    d, _ = grid
    csv_path = d / "depth.csv"
    header = csv_path.read_text().splitlines()[0]
    assert header.split(",")[:2] == ["easting_m", "northing_m"]
    truth, _ = read_geotiff(d / "depth.tif")
    with rasterio.open(d / "depth.tif") as tif:
        transform, epsg = tif.transform, tif.crs.to_epsg()
    meta, geoms, fields = ogr_read(csv_path, X_POSSIBLE_NAMES="easting_m", Y_POSSIBLE_NAMES="northing_m")
    assert meta["driver"] == "CSV" and meta["geometry_type"] == "Point"
    from pyproj import CRS

    assert CRS.from_user_input(meta["crs"]).to_epsg() == epsg, "CRS from depth.prj"
    assert len(geoms) == int(np.isfinite(truth[0]).sum())
    xy = shapely.get_coordinates(geoms)
    cols, rows = ~transform @ (xy[:, 0], xy[:, 1])
    cols, rows = np.floor(cols).astype(int), np.floor(rows).astype(int)
    np.testing.assert_allclose(fields["depth_m"].astype(float), truth[0][rows, cols], atol=6e-4)
    # The same points by their WGS84 columns, as QGIS's "delimited text" reads them.
    _, lonlat, _ = ogr_read(csv_path, X_POSSIBLE_NAMES="longitude", Y_POSSIBLE_NAMES="latitude")
    from pyproj import Transformer

    lon, lat = Transformer.from_crs(epsg, 4326, always_xy=True).transform(xy[:, 0], xy[:, 1])
    ll = shapely.get_coordinates(lonlat)
    np.testing.assert_allclose(ll[:, 0], lon, atol=1e-7)
    np.testing.assert_allclose(ll[:, 1], lat, atol=1e-7)


# --- the plan's exports -------------------------------------------------------------


@pytest.fixture(scope="module")
def exports(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("exports")
    reach = write_crop("rhine_ketsch_mannheim_de", d / "rhine_crop.geojson")
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "20", "-o", str(d / "r.plan"),
                 "--export", str(d / "r.geojson"), "--export", str(d / "r.kml")]) == 0
    return d


def _plan_runs(d: Path) -> tuple[int, list[tuple[float, float]], list[tuple[float, float]]]:
    """Number of line features a plan export should hold, the item coordinates, the markers."""
    plan = read_plan(d / "r.plan")
    runs = 1 + sum(
        (a.role, a.line) != (b.role, b.line) for a, b in zip(plan.items[1:], plan.items[2:], strict=False)
    )
    items = [(it.lon, it.lat) for it in plan.items]
    return runs, items, [plan.start_lonlat, items[-1]]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("driver,suffix", [("ESRI Shapefile", ".shp"), ("GPKG", ".gpkg")])
def test_plan_geojson_and_kml_convert_to_shapefile_and_geopackage(
    exports: Path, tmp_path: Path, driver: str, suffix: str
) -> None:
    d = exports
    n_lines, items, markers = _plan_runs(d)
    sources = [
        (d / "r.geojson", None, "lines"), (d / "r.markers.geojson", None, "markers"),
        (d / "r.kml", "lines", "lines"), (d / "r.kml", "markers", "markers"),
    ]
    assert {name for name, *_ in pyogrio.list_layers(d / "r.kml")} == {"lines", "markers"}
    for src, layer, what in sources:
        dst = tmp_path / f"{src.stem}_{src.suffix[1:]}_{what}{suffix}"
        ogr_convert(src, dst, driver, layer=layer)
        meta, geoms, fields = ogr_read(dst)
        if driver == "ESRI Shapefile":  # one geometry type per file; KML's are 3D
            assert meta["geometry_type"].split()[0] == ("LineString" if what == "lines" else "Point")
        if what == "lines":
            assert {g.geom_type for g in geoms} == {"LineString"}
            assert len(geoms) == n_lines, f"{src} ({layer}) -> {driver}"
            # Consecutive runs share their joining item: the vertices, deduplicated, are the items.
            coords = np.concatenate([shapely.get_coordinates(g)[1:] for g in geoms])
            np.testing.assert_allclose(coords, np.asarray(items[1:])[: len(coords)], atol=1e-8)
            np.testing.assert_allclose(shapely.get_coordinates(geoms[0])[0], items[0], atol=1e-8)
            assert len(coords) == len(items) - 1
            if "role" in fields:
                assert set(fields["role"]) >= {"survey", "turn"}
        else:
            assert {g.geom_type for g in geoms} == {"Point"} and len(geoms) == 2
            np.testing.assert_allclose(shapely.get_coordinates(geoms), np.asarray(markers), atol=1e-8)
    assert not list(d.glob("*.shp")), "nothing written beside the exports"


# --- the soundings' point exports ---------------------------------------------------


@pytest.fixture(scope="module")
def soundings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading

    from onboard.recorder import PositionFix, Recorder, RecorderSettings

    d = tmp_path_factory.mktemp("soundings")
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=d / "logs", min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("r7", b'{"fileType": "Plan"}')
    for k in range(60):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-5, -80.85 + k * 1e-5, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 2.0 + k / 100, 0.5, "DPT"))
        rec.tick()
    rec.end_run()
    return d / "logs", d


@pytest.mark.timeout(60)
def test_logs_export_csv_and_xyz_open_in_ogr_as_the_soundings(soundings: tuple[Path, Path]) -> None:
    logs, d = soundings
    for fmt in ("csv", "xyz", "geojson"):
        assert main(["logs", "export", "r7", "--format", fmt, "-o", str(d / f"r7.{fmt}"),
                     "--logs-dir", str(logs)]) == 0
    _, gj, gj_fields = ogr_read(d / "r7.geojson")
    assert len(gj) > 50
    truth = shapely.get_coordinates(gj)
    depth = gj_fields["depth_m"].astype(float)
    meta, pts, fields = ogr_read(d / "r7.csv", X_POSSIBLE_NAMES="longitude", Y_POSSIBLE_NAMES="latitude")
    assert meta["driver"] == "CSV" and meta["geometry_type"] == "Point"
    ok = fields["valid"].astype(int) == 1
    np.testing.assert_allclose(shapely.get_coordinates(np.asarray(pts)[ok]), truth, atol=1e-9)
    np.testing.assert_allclose(fields["depth_m"][ok].astype(float), depth, atol=1e-3)
    # The XYZ point list (lon lat depth, space-separated, no header) through OGR's CSV driver.
    meta, pts, fields = ogr_read(f"CSV:{d / 'r7.xyz'}", SEPARATOR="SPACE", HEADERS="NO",
                                 X_POSSIBLE_NAMES="field_1", Y_POSSIBLE_NAMES="field_2")
    assert len(pts) == len(gj)
    np.testing.assert_allclose(shapely.get_coordinates(pts), truth, atol=1e-9)
    np.testing.assert_allclose(fields["field_3"].astype(float), depth, atol=1e-3)
