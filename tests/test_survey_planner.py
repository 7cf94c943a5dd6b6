"""The whole chain: the planner's L-Cover plan, flown, mapped, and its gap re-planned.

`riverine plan` plans the fixture meander (the simulator's bed as truth); the
boat flies it with the sounder silent on one line. The survey tool must find
that line, plan exactly it, and the gap plan must read back through the
planner's plan-file reader; re-flying it closes the gap.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import survey_flight as sf

from missions.plans import planfile
from onboard.cli.main import main

SILENT = 3


@pytest.mark.timeout(120)
def test_lcover_plan_flown_with_a_silent_line_is_mapped_and_filled(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reach = sf.sim_reach(tmp_path, seed=3)
    plan_path = tmp_path / "reach.plan"
    assert main(["plan", str(tmp_path / "meander_3.geojson"), "--pattern", "lcover", "--spacing", "10",
                 "-o", str(plan_path)]) == 0
    plan = sf.plan_from_doc(json.loads(plan_path.read_text()), reach)
    assert len(plan.lines_local) > SILENT + 1
    run = sf.write_mcap(tmp_path / "run.mcap", reach, plan, sf.fly(reach, plan, seed=5), silent_lines=[SILENT])
    capsys.readouterr()

    assert main(["survey", "coverage", str(run), "--plan", str(plan_path), "--json"]) == 0
    cov = json.loads(capsys.readouterr().out)
    assert cov["lines_sonar_off"] == [SILENT]
    assert all(ln["status"] == "sounded" for ln in cov["lines"] if ln["id"] != SILENT)

    gaps_path = tmp_path / "gaps.plan"
    assert main(["survey", "fill", str(run), "--plan", str(plan_path), "-o", str(gaps_path), "--json"]) == 0
    fill = json.loads(capsys.readouterr().out)
    assert [ln["source_line"] for ln in fill["lines"]] == [SILENT]
    gaps = planfile.read_plan(gaps_path)  # the planner's own reader accepts it
    assert len(gaps.lines) == 1
    xy = np.column_stack(reach.proj.to_local([it.lon for it in gaps.items], [it.lat for it in gaps.items]))
    assert shapely.contains_xy(reach.water_local, xy[:, 0], xy[:, 1]).all()
    line = shapely.LineString(xy[gaps.lines[0].first_item : gaps.lines[0].last_item + 1])
    assert line.hausdorff_distance(plan.lines_local[SILENT]) < 5.0

    gplan = sf.plan_from_doc(json.loads(gaps_path.read_text()), reach)
    refly = sf.write_mcap(tmp_path / "refly.mcap", reach, gplan,
                          sf.fly(reach, gplan, seed=6, t0_ns=sf.T0_NS + 7200 * 10**9))
    assert main(["survey", "coverage", str(run), str(refly), "--plan", str(plan_path), "--json"]) == 0
    after = json.loads(capsys.readouterr().out)
    assert after["gaps"] == [] and after["lines_sonar_off"] == []

    tif = tmp_path / "depth.tif"
    assert main(["survey", "map", str(run), str(refly), "--plan", str(plan_path), "-o", str(tif), "--json"]) == 0
    capsys.readouterr()
    from missions.survey.raster import read_geotiff

    bands, meta = read_geotiff(tif)
    scale, tie = meta["ModelPixelScale"], meta["ModelTiepoint"]
    ny, nx = bands.shape[1:]
    ex = tie[3] + scale[0] * (np.arange(nx) + 0.5)
    ny_ = tie[4] - scale[1] * (np.arange(ny) + 0.5)
    gx, gy = np.meshgrid(ex, ny_)
    from pyproj import Transformer

    lon, lat = Transformer.from_crs(int(meta["ProjectedCSTypeGeoKey"]), 4326, always_xy=True).transform(gx, gy)
    truth = reach.truth(*reach.proj.to_local(lon, lat))
    ok = np.isfinite(bands[0]) & np.isfinite(truth)
    err = bands[0][ok] - truth[ok]
    assert float(np.sqrt(np.mean(err**2))) < 0.2
    assert 0.85 <= float(np.mean(np.abs(err) <= 2 * bands[1][ok])) <= 0.999
