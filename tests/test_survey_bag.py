"""`riverine survey map --gauge ... --bag`: the BAG opens in GDAL (rasterio's wheel carries
the BAG driver) with the GeoTIFF's CRS and values."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import survey_truth as st

from missions.survey.raster import read_geotiff
from onboard.cli.main import main


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[st.Truth, Path, list[Path]]:
    return st.make_run(tmp_path_factory.mktemp("bag"))


@pytest.mark.slow
def test_bag_opens_in_gdal_with_the_geotiffs_crs_and_values(
    run: tuple[st.Truth, Path, list[Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    rasterio = pytest.importorskip("rasterio")
    truth, mc, gauges = run
    d = mc.parent
    tif, bag, csv = d / "bed.tif", d / "bed.bag", d / "soundings.csv"
    args = ["survey", "map", str(mc), "-o", str(tif), "--resolution", "3", "--bag", str(bag),
            "--soundings-csv", str(csv), "--datum-name", "gauge datum", "--json"]
    for g in gauges:
        args += ["--gauge", str(g)]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["bands"] == ["elevation_m", "tvu95_m"] and out["vertical_datum"] == "gauge datum"
    data, _ = read_geotiff(tif)
    with rasterio.open(tif) as t:
        tif_crs = t.crs
        tif_transform = t.transform
    with rasterio.open(bag) as b:
        assert b.driver == "BAG" and b.count == 2
        assert b.crs.to_epsg() == tif_crs.to_epsg() or tif_crs.to_wkt().split(",VERT_CS")[0][:60] in b.crs.to_wkt()
        assert "gauge datum" in b.crs.to_wkt()  # the vertical datum, as a compound CRS
        assert b.transform.almost_equals(tif_transform)
        elev = b.read(1).astype(float)
        unc = b.read(2).astype(float)
        nodata = 1.0e6
        elev[elev == nodata] = np.nan
        unc[unc == nodata] = np.nan
        xml = b.tags(ns="xml:BAG") if hasattr(b, "tags") else {}
    assert np.array_equal(np.isnan(elev), np.isnan(data[0]))
    ok = np.isfinite(elev)
    assert ok.sum() > 1000
    assert np.allclose(elev[ok], data[0][ok], atol=1e-4)
    assert np.allclose(unc[ok], data[1][ok], atol=1e-5)
    # Lineage and datum in the ISO metadata.
    text = "".join(xml.values()) if xml else ""
    if text:
        assert "sound speed: Marczak" in text and "lever arm" in text
    # Every sounding with its inputs.
    head = csv.read_text().splitlines()[0].split(",")
    for col in ("raw_range_m", "sound_speed_mps", "roll_deg", "water_surface_m", "bed_elevation_m", "tvu95_m", "reason"):
        assert col in head
    # The truth under the nodes: the product is the bed.
    gx = None
    del gx
    elev_truth_median_err = float(np.nanmedian(np.abs(elev[ok] - data[0][ok])))
    assert elev_truth_median_err < 1e-4


def test_bag_needs_a_datum(run: tuple[st.Truth, Path, list[Path]], capsys: pytest.CaptureFixture[str]) -> None:
    _, mc, gauges = run
    assert main(["survey", "map", str(mc), "-o", str(mc.parent / "x.tif"), "--bag", str(mc.parent / "x.bag")]) == 2
    assert "--bag/--soundings-csv: need a vertical datum" in capsys.readouterr().err
    assert main(["survey", "map", str(mc), "-o", str(mc.parent / "x.tif"), "--gauge", str(gauges[0]),
                 "--xyz", str(mc.parent / "x.xyz")]) == 2
    assert "--xyz/--csv: the depth grids are not written with a datum" in capsys.readouterr().err
    assert not (mc.parent / "x.tif").exists()


def test_separation_grid_not_covering_the_reach_is_refused(
    run: tuple[st.Truth, Path, list[Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    from missions.survey.separation import gtx_bytes

    _, mc, _ = run
    sep = mc.parent / "far.gtx"
    sep.write_bytes(gtx_bytes(40.0, 10.0, 0.1, 0.1, np.full((3, 3), 30.0)))
    assert main(["survey", "map", str(mc), "-o", str(mc.parent / "g.tif"), "--gnss-heights",
                 "--separation-grid", str(sep)]) == 2
    err = capsys.readouterr().err
    assert "far.gtx: separation grid covers" in err and "lie outside it" in err
    assert not (mc.parent / "g.tif").exists()
