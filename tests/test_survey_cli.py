"""`riverine survey map|coverage|fill` through the dispatcher, as a crew runs them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import survey_flight as sf

from missions.survey.plans import read_plan
from missions.survey.raster import read_geotiff
from onboard.cli.main import main


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("cli")
    reach = sf.meander_reach(length_m=300.0)
    plan = sf.lines_plan(reach)
    (d / "reach.plan").write_text(json.dumps(plan.doc))
    log = sf.write_mcap(d / "run.mcap", reach, plan, sf.fly(reach, plan), silent_lines=[1])
    return log, d / "reach.plan"


def test_map_writes_geotiff_png_xyz_and_csv(run: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    log, _ = run
    out = log.parent / "depth.tif"
    assert main(["survey", "map", str(log), "-o", str(out), "--resolution", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["resolution_m"] == 3.0 and res["nodes_estimated"] > 1000
    data, meta = read_geotiff(out)
    assert data.shape[0] == 2 and np.isfinite(data[0]).sum() == res["nodes_estimated"]
    assert (log.parent / "depth.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (log.parent / "depth.csv").read_text().count("\n") == res["nodes_estimated"] + 1
    assert (log.parent / "depth.xyz").read_text().count("\n") == res["nodes_estimated"]
    assert "UTM" in (log.parent / "depth.prj").read_text()
    assert "<SRS>" in (log.parent / "depth.xyz.aux.xml").read_text()


def test_coverage_json_names_the_silent_line(run: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    log, plan = run
    png = log.parent / "cov.png"
    assert main(["survey", "coverage", str(log), "--plan", str(plan), "--png", str(png), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["lines_sonar_off"] == [1]
    assert len(res["gaps"]) == 1 and res["gaps"][0]["lines"] == [1]
    assert png.stat().st_size > 10_000


def test_fill_writes_a_plan_of_the_silent_line(run: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    log, plan = run
    out = log.parent / "gaps.plan"
    assert main(["survey", "fill", str(log), "--plan", str(plan), "-o", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert [ln["source_line"] for ln in res["lines"]] == [1]
    gaps = read_plan(out)
    assert len(gaps.lines) == 1
    assert gaps.plan.parameters["fill"]["source_lines"] == [1]


def test_bad_inputs_exit_2_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.mcap"
    assert main(["survey", "coverage", str(missing), "--footprint", "10"]) == 2
    assert "nope.mcap" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["survey", "map", str(junk), "-o", str(tmp_path / "x.tif")]) == 2
    assert "junk.mcap" in capsys.readouterr().err
    real = tmp_path / "real.mcap"
    reach = sf.meander_reach(length_m=200.0)
    plan = sf.lines_plan(reach)
    sf.write_mcap(real, reach, plan, sf.fly(reach, plan))
    assert main(["survey", "coverage", str(real), str(tmp_path / "." / "real.mcap")]) == 2
    assert "given more than once" in capsys.readouterr().err


def test_start_off_the_water_is_bad_input(run: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    log, plan = run
    out = log.parent / "never.plan"
    assert main(["survey", "fill", str(log), "--plan", str(plan), "-o", str(out), "--start", "0,0"]) == 2
    assert "--start" in capsys.readouterr().err and not out.exists()


def test_fill_after_a_complete_run_writes_nothing_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reach = sf.meander_reach(length_m=200.0)
    plan = sf.lines_plan(reach)
    (tmp_path / "r.plan").write_text(json.dumps(plan.doc))
    log = sf.write_mcap(tmp_path / "all.mcap", reach, plan, sf.fly(reach, plan))
    out = tmp_path / "gaps.plan"
    assert main(["survey", "fill", str(log), "--plan", str(tmp_path / "r.plan"), "-o", str(out)]) == 0
    assert "nothing to fill" in capsys.readouterr().out and not out.exists()
    # The overlay of a run without a gap (an empty gap polygon) is still drawn.
    png = tmp_path / "cov.png"
    assert main(["survey", "coverage", str(log), "--png", str(png)]) == 0
    assert "no gap" in capsys.readouterr().out and png.read_bytes()[:4] == b"\x89PNG"
    # Without a plan (none given, none attached) coverage needs a footprint.
    bare = tmp_path / "bare.mcap"
    flight = sf.fly(reach, plan)
    sf.write_mcap(bare, reach, plan, flight)
    assert main(["survey", "coverage", str(bare), "--footprint", "0"]) == 2
    assert "--footprint" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["map", "-o", "x.tif", "--resolution", "nan"], "--resolution"),
        (["map", "-o", "x.tif", "--max-distance", "-1"], "--max-distance"),
        (["map", "-o", "x.tif", "--neighbours", "100000"], "--neighbours: expected 4..64"),
        (["coverage", "--footprint", "inf"], "--footprint"),
        (["fill", "--plan", "PLAN", "-o", "g.plan", "--footprint", "nan"], "--footprint"),
    ],
)
def test_bad_numbers_exit_2_naming_the_option(
    run: tuple[Path, Path], capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    log, plan = run
    argv = [str(plan) if a == "PLAN" else str(log.parent / a) if a.endswith((".tif", ".plan")) else a
            for a in argv]
    assert main(["survey", argv[0], str(log), *argv[1:]]) == 2
    assert message in capsys.readouterr().err
