"""``riverine plan --boats N``: the reach cut between boats (issue 24), on crops of the five
shared rivers: the parts' predicted times within 10 % of each other, the boats' union
covering what one boat's plan covers (>= 99 %), no path or fence in another boat's part
beyond the seam overlap; the plan files and their fences; bad input exits 2, no files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from rivercrops import CROPS, crop, write_crop
from shapely.geometry import Point, Polygon

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.planner.split import Fleet, plan_fleet
from missions.plans.fleet import boat_path, coverage_figures, intrusion_figures
from missions.plans.planfile import read_plan
from onboard.cli.main import main

OVERLAP_M = 20.0


@pytest.mark.timeout(400)
@pytest.mark.parametrize("name", sorted(CROPS))
def test_parts_balanced_covering_and_apart(name: str) -> None:
    river = crop(name)
    params = PlanParams(spacing_m=10.0)
    single = plan_path(river, "lcover", params)
    for n in (2, 3):
        fp = plan_fleet(river, "lcover", params, Fleet((2.0,) * n, OVERLAP_M), single=single)
        times = [p.time_s for p in fp.parts]
        assert len(times) == n and min(times) > 0
        assert (max(times) - min(times)) / min(times) <= 0.10, (name, n, times)
        cov = coverage_figures(fp, params.footprint)
        assert cov["union_of_single_pct"] >= 99.0, (name, n, cov)
        for row in intrusion_figures(fp):
            assert row["path_beyond_m"] <= 1.0 and row["fence_beyond_m2"] <= 1.0, (name, n, row)
        # The parts tile the water: together all of it, pairwise no area in common.
        parts = [p.part for p in fp.parts]
        assert abs(shapely.union_all(parts).area - river.water_local.area) < 1e-3 * river.water_local.area
        for i in range(n):
            for j in range(i + 1, n):
                assert parts[i].intersection(parts[j]).area < 1.0
        # Each seam is crossed by one crossline, of the boat before it, in the next one's part.
        assert [len(p.crosslines) for p in fp.parts] == [1] * (n - 1) + [0]
        for p, nxt in zip(fp.parts, fp.parts[1:], strict=False):
            ids = set(p.crosslines)
            pts = p.pts_in(river)
            on = [k for k, ln in enumerate(p.path.lines) if ln in ids]
            cross = shapely.LineString(pts[min(on) - 1: max(on) + 1])
            # It crosses the next boat's lines (what the crossline check pairs).
            hits = shapely.get_num_geometries(cross.intersection(shapely.LineString(nxt.pts_in(river))))
            assert hits >= 2, (name, n, p.boat, hits)


def test_faster_boat_takes_a_longer_part() -> None:
    river = crop("neckar_heidelberg_de")
    fp = plan_fleet(river, "lcover", PlanParams(spacing_m=10.0), Fleet((2.5, 1.5), OVERLAP_M))
    fast, slow = fp.parts
    assert fast.part.area > 1.3 * slow.part.area
    assert (max(fast.time_s, slow.time_s) - min(fast.time_s, slow.time_s)) / min(fast.time_s, slow.time_s) <= 0.10


def _fence(plan_file: Path) -> Polygon:
    plan = read_plan(plan_file)
    shell = [(lon, lat) for lat, lon in plan.fence_inclusion[0]]
    holes = [[(lon, lat) for lat, lon in ring] for ring in plan.fence_exclusion]
    return Polygon(shell, holes)


def test_cli_writes_one_plan_per_boat_with_its_fence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reach = write_crop("thames_london_uk", tmp_path / "thames.geojson")
    out = tmp_path / "out.plan"
    m = crop("thames_london_uk")
    launch = m.end_lonlat  # the second boat launches at the far end: it flies its part from there
    args = ["plan", str(reach), "--pattern", "lcover", "--spacing", "10", "--boats", "2", "-o", str(out),
            "--preview", str(tmp_path / "fleet.png"), "--launch", f"{m.start_lonlat[0]},{m.start_lonlat[1]}",
            "--launch", f"{launch[0]},{launch[1]}", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["boats"] == 2 and res["time_spread_pct"] <= 10.0
    assert res["coverage"]["union_of_single_pct"] >= 99.0
    files = [boat_path(out, k) for k in (1, 2)]
    assert [p.name for p in files] == ["out.boat1.plan", "out.boat2.plan"]
    assert (tmp_path / "fleet.png").stat().st_size > 10_000
    plans = [read_plan(f) for f in files]
    fences = [_fence(f) for f in files]
    for plan, fence in zip(plans, fences, strict=True):
        pts = shapely.points([(it.lon, it.lat) for it in plan.items])
        assert shapely.covered_by(pts, fence.buffer(1e-6)).all()  # the path inside its own fence
        assert plan.parameters["fleet"]["boats"] == 2
    assert plans[0].parameters["crosslines"]["lines"] and "crosslines" not in plans[1].parameters
    # The fences overlap only at the seam: far less than either part.
    assert fences[0].intersection(fences[1]).area < 0.2 * min(f.area for f in fences)
    # Boat 2 starts at the end nearer its launch: the reach's far end.
    first = plans[1].items[0]
    far = np.hypot(first.lon - launch[0], first.lat - launch[1])
    assert far < 0.001, far  # degrees: ~100 m
    assert res["parts"][1]["launch_to_start_m"] is not None


def test_too_many_boats_exit_2_names_the_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reach = write_crop("neckar_heidelberg_de", tmp_path / "neckar.geojson")
    out = tmp_path / "out.plan"
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "10", "--boats", "12", "--seam-overlap", "60",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--boats" in err and "12" in err and "at most 10 boat" in err, err
    assert list(tmp_path.iterdir()) == [reach]


@pytest.mark.parametrize("extra, says", [
    (["--boats", "2", "--boat-speeds", "2,2,2"], "--boats"),
    (["--boat-speeds", "2,fast"], "--boat-speeds"),
    (["--boat-speeds", "2,-1"], "--boat-speeds"),
    (["--boats", "2", "--seam-overlap", "-5"], "--seam-overlap"),
    (["--boats", "2", "--launch", "8.7,49.4"], "--launch"),
    (["--launch", "8.7,49.4"], "--launch"),
])
def test_bad_fleet_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str],
                                  says: str) -> None:
    reach = write_crop("neckar_heidelberg_de", tmp_path / "neckar.geojson")
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "10", "-o", str(tmp_path / "o.plan"),
                 *extra]) == 2
    assert says in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [reach]


def test_launch_on_land_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = crop("neckar_heidelberg_de")
    reach = write_crop("neckar_heidelberg_de", tmp_path / "neckar.geojson")
    far = m.water_wgs84.exterior.interpolate(0.0)
    land = (far.x + 0.01, far.y + 0.01)
    assert not m.water_wgs84.contains(Point(land))
    s = m.start_lonlat
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "10", "-o", str(tmp_path / "o.plan"),
                 "--boats", "2", "--launch", f"{s[0]},{s[1]}", "--launch", f"{land[0]},{land[1]}"]) == 2
    assert "boat 2" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [reach]


def test_balanced_under_a_current() -> None:
    """With --current the parts are timed by the current-aware model (upstream legs slower)."""
    river = crop("neckar_heidelberg_de")
    still = plan_fleet(river, "lcover", PlanParams(spacing_m=10.0), Fleet((2.0, 2.0), OVERLAP_M))
    fp = plan_fleet(river, "lcover", PlanParams(spacing_m=10.0, current="uniform:0.5"), Fleet((2.0, 2.0), OVERLAP_M))
    times = [p.time_s for p in fp.parts]
    assert (max(times) - min(times)) / min(times) <= 0.10, times
    assert min(times) > 1.02 * max(p.time_s for p in still.parts)  # half the legs stem the current
    assert all(p.path.time is not None and p.time_s == p.path.time.total_s for p in fp.parts)
