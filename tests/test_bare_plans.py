"""Plans edited elsewhere: a ``.plan`` without its ``riverine`` block.

QGroundControl drops the keys it does not know when it saves a plan, and other
planners never write one. Every reader (``missions.plans.planfile``, the executor's
``onboard.executor.plan``, the survey's ``missions.survey.plans``) then takes each
leg as a survey line and says so; metrics, mission load on the simulator and
survey coverage/fill work on such a plan.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import survey_flight as sf
from rivercrops import write_crop
from test_daemon_mission_e2e import Daemon, sim_and_config  # noqa: F401 (a fixture)

from missions.plans.planfile import read_plan
from onboard.cli.main import main
from onboard.executor.plan import parse_plan as executor_parse_plan

BARE_WARNING = "no 'riverine' block"


def bare(doc: dict[str, Any]) -> dict[str, Any]:
    """The plan as QGroundControl saves it again: the same, less the ``riverine`` key."""
    return {k: v for k, v in doc.items() if k != "riverine"}


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    d = tmp_path_factory.mktemp("bare")
    reach = write_crop("rhine_ketsch_mannheim_de", d / "rhine_crop.geojson")
    full = d / "r.plan"
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "20", "-o", str(full)]) == 0
    qgc = d / "r-qgc.plan"
    qgc.write_text(json.dumps(bare(json.loads(full.read_text())), indent=4))
    return reach, full, qgc


def test_every_reader_takes_each_leg_as_a_line_and_warns(planned: tuple[Path, Path, Path]) -> None:
    _, full, qgc = planned
    whole = read_plan(full)
    plan = read_plan(qgc)
    n = len(plan.items)
    assert n == len(whole.items) and not whole.warnings
    assert [(it.lat, it.lon) for it in plan.items] == [(it.lat, it.lon) for it in whole.items]
    assert [it.role for it in plan.items] == ["transit"] + ["survey"] * (n - 1)
    assert [(ln.first_item, ln.last_item) for ln in plan.lines] == [(k - 1, k) for k in range(1, n)]
    assert sum(ln.length_m for ln in plan.lines) == pytest.approx(whole.metrics["path_length_m"], rel=2e-3)
    assert plan.start_lonlat == (plan.items[0].lon, plan.items[0].lat)
    assert len(plan.warnings) == 1 and BARE_WARNING in plan.warnings[0] and str(qgc) in plan.warnings[0]
    ex = executor_parse_plan(qgc.read_text(), source=str(qgc))
    assert len(ex.items) == n and len(ex.lines) == n - 1 and ex.warnings == plan.warnings
    assert ex.total_length_m == pytest.approx(sum(ln.length_m for ln in plan.lines), rel=1e-3)
    # A riverine block that is there but broken is still an error, not a bare plan.
    broken = json.loads(full.read_text())
    broken["riverine"] = 5
    from onboard.executor.errors import PlanRejected

    with pytest.raises(PlanRejected, match="riverine: expected a JSON object"):
        executor_parse_plan(json.dumps(broken), source="x.plan")


def test_metrics_of_a_bare_plan_against_the_map(
    planned: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    reach, full, qgc = planned
    assert main(["metrics", str(full), "--map", str(reach), "--json"]) == 0
    want = json.loads(capsys.readouterr().out)["metrics"]
    assert main(["metrics", str(qgc), "--map", str(reach), "--footprint", "20", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert any(BARE_WARNING in w for w in got["warnings"])
    assert got["metrics"]["path_length_m"] == pytest.approx(want["path_length_m"], rel=1e-3)
    # Every leg counts as survey: the whole path sweeps the same water.
    assert got["metrics"]["covered_area_pct"] >= want["covered_area_pct"] - 0.5
    # Without the footprint it is bad input that says what to give.
    assert main(["metrics", str(qgc), "--map", str(reach)]) == 2
    err = capsys.readouterr().err
    assert "footprint_m" in err and "--footprint" in err and str(qgc) in err
    assert main(["metrics", str(qgc), "--footprint", "20"]) == 0  # the geofence as the map
    assert f"warning: {qgc}: {BARE_WARNING}" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_survey_coverage_and_fill_of_a_bare_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    reach = sf.meander_reach(length_m=300.0)
    plan = sf.lines_plan(reach)
    qgc = tmp_path / "reach.plan"
    qgc.write_text(json.dumps(bare(plan.doc)))
    log = sf.write_mcap(tmp_path / "run.mcap", reach, plan, sf.fly(reach, plan), silent_lines=[1])
    assert main(["survey", "coverage", str(log), "--plan", str(qgc), "--footprint", "10", "--json"]) == 0
    out = capsys.readouterr()
    assert f"warning: {qgc}: {BARE_WARNING}" in out.err
    cov = json.loads(out.out)
    # The legs of the original line 1 (flown with the sonar off) are the legs reported.
    line1 = next(ln for ln in plan.doc["riverine"]["lines"] if ln["id"] == 1)
    legs_of_line1 = set(range(line1["first_item"], line1["last_item"]))
    assert cov["gaps"] and set(cov["lines_sonar_off"]) <= legs_of_line1
    assert len(set(cov["lines_sonar_off"])) >= len(legs_of_line1) - 1
    gaps = tmp_path / "gaps.plan"
    assert main(["survey", "fill", str(log), "--plan", str(qgc), "--footprint", "10", "-o", str(gaps),
                 "--json"]) == 0
    fill = json.loads(capsys.readouterr().out)
    assert fill["lines"] and {s["source_line"] for s in fill["lines"]} <= legs_of_line1
    # The gap plan runs along the silent line and is a full plan again.
    gap_plan = read_plan(gaps)
    assert not gap_plan.warnings and gap_plan.pattern == "unknown"
    assert gap_plan.parameters["footprint_m"] == 10.0  # what the fill assumed, kept
    xy = plan.path_local[line1["first_item"]:line1["last_item"] + 1]
    silent = shapely.LineString(xy)
    gx, gy = reach.proj.to_local(np.array([it.lon for it in gap_plan.items]),
                                 np.array([it.lat for it in gap_plan.items]))
    on_line = [silent.distance(shapely.Point(x, y)) < 3.0 for x, y, it in
               zip(gx, gy, gap_plan.items, strict=True) if it.role == "survey"]
    assert on_line and all(on_line)


@pytest.mark.timeout(150)
def test_mission_load_of_a_bare_plan_on_the_simulator(
    sim_and_config: tuple[Any, Path, Path], tmp_path: Path,  # noqa: F811 (the fixture imported above)
) -> None:
    _sim, cfg, plan_path = sim_and_config
    doc = json.loads(plan_path.read_text())
    n = len(doc["mission"]["items"])
    qgc = tmp_path / "qgc.plan"
    qgc.write_text(json.dumps(bare(doc), indent=4))
    d = Daemon(tmp_path, cfg)
    try:
        load = d.cli("mission", "load", str(qgc))
        assert load.returncode == 0, load.stderr
        assert "loaded qgc.plan" in load.stdout and f"{n} items, {n - 1} lines" in load.stdout
        assert f"warning: qgc.plan: {BARE_WARNING}" in load.stderr
        st = d.wait(lambda s: s["mission"]["state"] == "ready", 30, "upload")
        assert st["mission"]["items"] == n and st["mission"]["line"]["count"] == n - 1
        assert d.cli("mission", "start").returncode == 0
        st = d.wait(lambda s: s["mission"]["state"] == "running"
                    and (s["mission"]["line"]["id"] or 0) >= 1, 60, "the boat on its second leg")
        assert st["mission"]["line"]["role"] == "survey"
        assert d.cli("mission", "abort").returncode == 0
    finally:
        assert d.stop() == 0
