"""The current model (missions/planner/current.py), the time model (timing.py) and
`riverine plan --current/--boat-speed`'s bad input: exit 2 naming the value, nothing written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from pyproj import Transformer
from shapely.geometry import Polygon

from missions.errors import BadInputError
from missions.planner.current import CurrentSpec, build_current, velocity_geotiff_bytes
from missions.planner.frame import ReachFrame
from missions.planner.timing import BoatModel, predict
from missions.river.geo import LocalProjection
from missions.river.maps import MapProvenance, RiverMap, from_polygon
from onboard.cli.main import main

PROJ = LocalProjection(10.0, 45.0)
X = -300.0  # the strip's upstream end in its map's local frame (centred on the map)
PROV = MapProvenance("strip", "0" * 64, "polygon", "EPSG:4326", None)
W, L = 60.0, 600.0


def strip() -> RiverMap:
    poly = Polygon([(0, -W / 2), (L, -W / 2), (L, W / 2), (0, W / 2)])
    s, e = PROJ.to_wgs84(0.0, 0.0), PROJ.to_wgs84(L, 0.0)
    return from_polygon(PROJ.geometry_to_wgs84(poly), PROV, start=(float(s[0]), float(s[1])),
                        end=(float(e[0]), float(e[1])))


@pytest.fixture(scope="module")
def river() -> RiverMap:
    return strip()


@pytest.fixture(scope="module")
def frame(river: RiverMap) -> ReachFrame:
    return ReachFrame.build(river.water_local, river.start_local, river.end_local, margin_m=3.0, step_m=10.0,
                            extend_ends=True)


P = strip().projection


def map_file(river: RiverMap, path: Path) -> Path:
    path.write_text(json.dumps({"type": "Feature", "properties": {
        "start_lonlat": list(river.start_lonlat), "end_lonlat": list(river.end_lonlat)},
        "geometry": shapely.geometry.mapping(river.water_wgs84)}))
    return path


def grid_file(path: Path, east: float, north: float, x_range: tuple[float, float], depth: bool = False,
              proj: LocalProjection | None = None) -> Path:
    """A GeoTIFF in UTM 32N over local x in ``x_range`` and the whole width; ``depth``: band 1
    is a depth deepest 10 m right of the centre (band 2 ignored)."""
    proj = proj or strip().projection  # the river's own local frame: x from −L/2 to L/2
    to_utm = Transformer.from_crs(proj.crs, "EPSG:32632", always_xy=True)
    x0, y0 = to_utm.transform(x_range[0], W)
    x1, y1 = to_utm.transform(x_range[1], -W)
    cell = 2.0
    nx, ny = int((x1 - x0) / cell) + 1, int((y0 - y1) / cell) + 1
    e = np.full((ny, nx), east)
    n = np.full((ny, nx), north)
    if depth:
        back = Transformer.from_crs("EPSG:32632", proj.crs, always_xy=True)
        gx, gy = np.meshgrid(x0 + cell * (np.arange(nx) + 0.5), y0 - cell * (np.arange(ny) + 0.5))
        _, ly = back.transform(gx, gy)
        e = np.maximum(0.1, 4.0 - np.abs(ly + 10.0) / 8.0)
    path.write_bytes(velocity_geotiff_bytes(e, n, x0, y0, cell, 32632))
    return path


def test_spec_syntax() -> None:
    assert CurrentSpec.parse("1.5") == CurrentSpec("uniform", 1.5)
    assert CurrentSpec.parse("uniform:-0.5") == CurrentSpec("uniform", -0.5)
    assert CurrentSpec.parse("profile:1") == CurrentSpec("profile", 1.0)
    assert CurrentSpec.parse("profile:1:/x/depth.tif") == CurrentSpec("profile", 1.0, "/x/depth.tif")
    assert CurrentSpec.parse("grid:v.tif") == CurrentSpec("grid", 0.0, "v.tif")
    for bad in ("fast", "uniform:x", "profile:-1", "grid:", "uniform:1:f.tif", "uniform:nan"):
        with pytest.raises(BadInputError, match="--current"):
            CurrentSpec.parse(bad)


def test_uniform_flows_from_v_s_to_the_far_end(frame: ReachFrame) -> None:
    c = build_current(CurrentSpec("uniform", 1.2), frame, P)
    v = c.at(np.asarray([[X + 100.0, 0.0], [X + 300.0, 20.0]]))
    assert np.allclose(v, [[1.2, 0.0], [1.2, 0.0]], atol=1e-3)
    back = build_current(CurrentSpec("uniform", -1.2), frame, P).at(np.asarray([[X + 100.0, 0.0]]))
    assert np.allclose(back, [[-1.2, 0.0]], atol=1e-3)


def test_profile_is_fastest_mid_channel(frame: ReachFrame) -> None:
    c = build_current(CurrentSpec("profile", 1.0), frame, P)
    ys = np.asarray([0.0, 15.0, -15.0, 28.0])
    v = c.at(np.column_stack([np.full(4, X + 300.0), ys]))[:, 0]
    assert v[0] == pytest.approx(1.0, abs=0.01)
    assert v[1] == pytest.approx(0.75 ** (2 / 3), abs=0.02) and v[2] == pytest.approx(v[1], abs=0.02)
    assert 0 < v[3] < 0.3


def test_profile_from_a_depth_map(frame: ReachFrame, tmp_path: Path) -> None:
    tif = grid_file(tmp_path / "depth.tif", 0.0, 0.0, (X - 50.0, X + L + 50.0), depth=True)
    c = build_current(CurrentSpec("profile", 1.0, str(tif)), frame, P)
    ys = np.linspace(-25, 25, 51)
    v = c.at(np.column_stack([np.full(len(ys), X + 300.0), ys]))[:, 0]
    assert abs(ys[int(np.argmax(v))] + 10.0) <= 2.0  # over the deepest water, not mid-channel
    assert v.max() == pytest.approx(1.0, abs=0.02)


def test_grid_current_and_its_extent(frame: ReachFrame, tmp_path: Path) -> None:
    tif = grid_file(tmp_path / "v.tif", 0.7, -0.2, (X - 50.0, X + L + 50.0))
    v = build_current(CurrentSpec("grid", 0.0, str(tif)), frame, P).at(np.asarray([[X + 200.0, 5.0]]))
    assert np.allclose(v, [[0.7, -0.2]], atol=1e-4)
    half = grid_file(tmp_path / "half.tif", 0.7, 0.0, (X - 50.0, X + L / 2))
    with pytest.raises(BadInputError, match="does not cover the reach"):
        build_current(CurrentSpec("grid", 0.0, str(half)), frame, P)


def test_time_of_a_straight_leg_with_and_across_the_current(frame: ReachFrame) -> None:
    boat = BoatModel(2.5)
    c = build_current(CurrentSpec("uniform", 1.0), frame, P)
    down = predict(np.asarray([[X + 50.0, 0.0], [X + 550.0, 0.0]]), c, boat)
    up = predict(np.asarray([[X + 550.0, 0.0], [X + 50.0, 0.0]]), c, boat)
    across = predict(np.asarray([[X + 300.0, -25.0], [X + 300.0, 25.0]]), c, boat)
    assert down.moving_s == pytest.approx(500 / 3.5, rel=1e-3)
    assert up.moving_s == pytest.approx(500 / 1.5, rel=1e-3)
    assert across.moving_s == pytest.approx(50 / math.sqrt(2.5**2 - 1.0), rel=1e-3)  # crabbing
    capped = predict(np.asarray([[X + 50.0, 0.0], [X + 550.0, 0.0]]), c, BoatModel(2.5, wp_speed_mps=2.0))
    assert capped.moving_s == pytest.approx(500 / 2.0, rel=1e-3)
    # A U-turn costs time, a straight-on waypoint none.
    turn = predict(np.asarray([[X + 50.0, 0.0], [X + 300.0, 0.0], [X + 50.0, 10.0]]), c, boat)
    assert turn.turns_s > 2.0
    assert predict(np.asarray([[X + 50.0, 0.0], [X + 300.0, 0.0], [X + 550.0, 0.0]]), c, boat).turns_s < 0.01


@pytest.mark.parametrize(("extra", "field", "value"), [
    (["--current", "profile:3.0", "--boat-speed", "2.5"], "--current", "3.00 m/s"),
    (["--current", "uniform:2.5", "--boat-speed", "2.5"], "--current", "2.50 m/s"),
    (["--boat-speed", "0"], "boat_speed_mps", "0.0"),
    (["--boat-speed", "-1"], "boat_speed_mps", "-1.0"),
    (["--wp-speed", "0"], "wp_speed_mps", "0.0"),
    (["--current", "grid:{half}"], "extent", "does not cover the reach"),
    (["--current", "grid:{missing}"], "--current", "no such file"),
])
def test_bad_current_input_exits_2_naming_it(river: RiverMap, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             extra: list[str], field: str, value: str) -> None:
    mp = map_file(river, tmp_path / "strip.geojson")
    half = grid_file(tmp_path / "half.tif", 0.7, 0.0, (X - 50.0, X + L / 2))
    extra = [e.format(half=half, missing=tmp_path / "nope.tif") for e in extra]
    out = tmp_path / "p.plan"
    rc = main(["plan", str(mp), "--pattern", "lcover", "--spacing", "10", "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and value in err, err
    assert not out.exists()


def test_plan_with_a_current_stores_and_reprints_the_time(river: RiverMap, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    mp = map_file(river, tmp_path / "strip.geojson")
    out = tmp_path / "p.plan"
    assert main(["plan", str(mp), "--pattern", "lcover", "--spacing", "10", "-o", str(out), "--current",
                 "profile:1.0", "--boat-speed", "2.5", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    assert m["predicted_time_s"] > m["time_bound_s"] > 0
    doc = json.loads(out.read_text())["riverine"]
    assert doc["parameters"]["current"] == "profile:1.0" and doc["parameters"]["boat_speed_mps"] == 2.5
    assert main(["metrics", str(out), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)["metrics"]
    assert again["predicted_time_s"] == pytest.approx(m["predicted_time_s"], rel=0.02)
    assert main(["metrics", str(out)]) == 0
    assert "predicted survey time" in capsys.readouterr().out
