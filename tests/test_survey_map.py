"""`riverine survey map`: the depth grid against the truth, and its files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
import survey_flight as sf

from missions.survey import raster
from missions.survey.coverage import assess_coverage
from missions.survey.depthmap import DepthMap, build_depth_map
from missions.survey.errors import NoSoundingsError
from missions.survey.gridding import GridSpec, Variogram, bin_soundings, grid_depth, krige
from missions.survey.logs import read_logs
from missions.survey.plans import parse_plan


@pytest.fixture(scope="module")
def survey(tmp_path_factory: pytest.TempPathFactory) -> tuple[sf.Reach, Path]:
    d = tmp_path_factory.mktemp("map")
    # The truth is the simulator's seeded river bed (onboard.sim.bathymetry).
    reach = sf.sim_reach(d, seed=1)
    plan = sf.lines_plan(reach, spacing_m=10.0)
    flight = sf.fly(reach, plan, depth_noise_m=0.05, position_noise_m=0.1, seed=7)
    return reach, sf.write_mcap(d / "full.mcap", reach, plan, flight)


@pytest.fixture(scope="module")
def depth_map(survey: tuple[sf.Reach, Path]) -> tuple[DepthMap, np.ndarray, np.ndarray]:
    reach, path = survey
    log = read_logs([path])
    plan = parse_plan(log.plans[0], "attached")
    dm = build_depth_map(log, plan, resolution_m=2.0)
    gx, gy = dm.grid.spec.centres()
    lon, lat = dm.frame.to_lonlat(gx, gy)
    truth = reach.truth(*reach.proj.to_local(lon, lat))
    covered = shapely.contains_xy(assess_coverage(log, plan).achieved_xy, gx, gy)
    return dm, truth, covered


@pytest.mark.timeout(60)
def test_depth_rmse_and_uncertainty_calibration_against_truth(
    depth_map: tuple[DepthMap, np.ndarray, np.ndarray],
) -> None:
    dm, truth, covered = depth_map
    covered &= np.isfinite(truth)
    est = covered & np.isfinite(dm.grid.depth_m)
    assert est.sum() > 0.95 * covered.sum(), "covered water left unestimated"
    err = dm.grid.depth_m[est] - truth[est]
    rmse = float(np.sqrt(np.mean(err**2)))
    # 10 m line spacing over a 5 m deep channel with a scour hole and a bar:
    # measured 0.087 m here, 0.071-0.085 m over bed seeds 0-3 (docs/survey.md).
    assert rmse < 0.15, f"RMSE {rmse:.3f} m over the covered water"
    within = float(np.mean(np.abs(err) <= 2.0 * dm.grid.sigma_m[est]))
    # ±2σ should hold ~95 % of the truth; measured 97.9 % here, 98.2-99.3 % over
    # seeds 0-3: a little conservative (the errors are heavier-tailed than Gaussian
    # round the scour hole and the bar, and the model is isotropic).
    assert 0.90 <= within <= 0.995, f"{within:.3f} of true depths within ±2σ"
    # And not uselessly wide: the typical 2σ is well under the depth range.
    assert 2.0 * float(np.median(dm.grid.sigma_m[est])) < 0.1 * float(np.ptp(truth[est]))
    # Sharper where there is data: on the lines sigma is a fraction of between them.
    assert np.nanpercentile(dm.grid.sigma_m[est], 10) < 0.5 * np.nanpercentile(dm.grid.sigma_m[est], 90)


def test_variogram_nugget_recovers_the_sounder_noise(depth_map: tuple[DepthMap, np.ndarray, np.ndarray]) -> None:
    dm, _, _ = depth_map
    # Noise injected: 0.05 m on depth, plus 0.1 m of position jitter on a gentle slope.
    assert 0.04 <= dm.grid.variogram.nugget_m2**0.5 <= 0.07


def test_geotiff_has_both_bands_georeference_and_no_data_off_the_water(
    depth_map: tuple[DepthMap, np.ndarray, np.ndarray], tmp_path: Path
) -> None:
    dm, _, _ = depth_map
    path = tmp_path / "d.tif"
    path.write_bytes(raster.geotiff_bytes(dm))
    data, meta = raster.read_geotiff(path)
    assert data.shape == (2, dm.grid.spec.ny, dm.grid.spec.nx)
    np.testing.assert_allclose(data[0], dm.grid.depth_m.astype(np.float32), equal_nan=True)
    np.testing.assert_allclose(data[1], dm.grid.sigma_m.astype(np.float32), equal_nan=True)
    assert int(meta["ProjectedCSTypeGeoKey"]) == dm.frame.epsg
    assert list(meta["ModelPixelScale"][:2]) == [2.0, 2.0]
    # Tie point: the upper-left corner of the upper-left cell.
    tie = meta["ModelTiepoint"]
    assert tie[3] == pytest.approx(dm.grid.spec.x0_m - 1.0)
    assert tie[4] == pytest.approx(dm.grid.spec.y0_m + 1.0)
    gx, gy = dm.grid.spec.centres()
    off_water = ~shapely.contains_xy(dm.water_xy, gx, gy)
    assert off_water.any() and np.isnan(data[0][off_water]).all() and np.isnan(data[1][off_water]).all()


def test_xyz_and_csv_list_every_estimated_node(depth_map: tuple[DepthMap, np.ndarray, np.ndarray]) -> None:
    dm, _, _ = depth_map
    n = int(np.isfinite(dm.grid.depth_m).sum())
    xyz = np.loadtxt(raster.xyz_bytes(dm).decode().splitlines())
    assert xyz.shape == (n, 3)
    # GDAL's XYZ order: rows of one northing together, north to south, east-going within.
    assert (np.diff(xyz[:, 1]) <= 0).all()
    same_row = np.diff(xyz[:, 1]) == 0
    assert (np.diff(xyz[:, 0])[same_row] > 0).all()
    lines = raster.csv_bytes(dm).decode().splitlines()
    assert lines[0] == ",".join(raster.CSV_COLUMNS)
    rows = np.loadtxt(lines[1:], delimiter=",")
    assert len(rows) == n
    np.testing.assert_allclose(rows[:, [0, 1, 4]], xyz, atol=1e-9)
    lon, lat = dm.frame.to_lonlat(rows[:, 0], rows[:, 1])
    np.testing.assert_allclose(lon, rows[:, 2], atol=1e-7)
    np.testing.assert_allclose(lat, rows[:, 3], atol=1e-7)


def test_kriging_honours_data_and_reports_the_prior_far_away() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 50, 400)
    y = rng.uniform(0, 50, 400)
    z = 2.0 + 0.05 * x
    bins = bin_soundings(x, y, z, 1.0)
    vario = Variogram(nugget_m2=1e-4, sill_m2=1.0, range_m=20.0)
    d, s, near = krige(bins, np.array([25.0, 500.0]), np.array([25.0, 500.0]), vario, k=16)
    assert d[0] == pytest.approx(2.0 + 0.05 * 25.0, abs=0.02)
    assert s[0] < 0.1
    # Far from every bin the estimate is the local mean and sigma at least the prior's.
    assert s[1] >= 1.0 and near[1] > 400


def test_a_log_without_valid_soundings_is_bad_input(tmp_path: Path) -> None:
    reach = sf.meander_reach(length_m=200.0)
    plan = sf.lines_plan(reach)
    flight = sf.fly(reach, plan)
    flight.line[:] = 0  # every sounding on "line 0", which is flagged invalid
    path = sf.write_mcap(tmp_path / "dead.mcap", reach, plan, flight, invalid_lines=[0])
    with pytest.raises(NoSoundingsError, match="dead.mcap") as info:
        build_depth_map(read_logs([path]), None)
    assert info.value.exit_code == 2


def test_gridded_depths_never_rise_above_the_surface() -> None:
    # A bank that shoals to almost nothing, sounded with noise (a draft set a little
    # wrong gives depths below the surface of a few centimetres either way): the
    # kriged bed must still stay below the surface.
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 100.0, 4000)
    y = rng.uniform(0.0, 40.0, 4000)
    z = np.clip(0.15 * (20.0 - y), 0.02, None) + rng.normal(0.0, 0.08, x.size)
    assert (z < 0).any()
    spec = GridSpec.covering(0.0, -10.0, 100.0, 50.0, 2.0)
    mask = np.ones((spec.ny, spec.nx), bool)
    grid = grid_depth(x, y, z, spec, mask, max_distance_m=25.0)
    assert np.isfinite(grid.depth_m).sum() > 1000
    assert np.nanmin(grid.depth_m) >= 0.0
