"""`riverine survey coverage` and `fill`: a gap made on purpose is found and planned."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import survey_flight as sf
from shapely.geometry import LineString, Point

from missions.plans import planfile
from missions.survey.coverage import CoverageReport, assess_coverage
from missions.survey.fill import WaterRouter, _order, plan_fill, route_metrics
from missions.survey.logs import read_logs
from missions.survey.planout import fill_plan
from missions.survey.plans import SurveyPlan, parse_plan

SILENT = 2


@pytest.fixture(scope="module")
def reach() -> sf.Reach:
    return sf.meander_reach()


@pytest.fixture(scope="module")
def flown(reach: sf.Reach, tmp_path_factory: pytest.TempPathFactory) -> tuple[sf.Plan, sf.Flight, Path]:
    plan = sf.lines_plan(reach, spacing_m=10.0)
    flight = sf.fly(reach, plan, seed=3)
    return plan, flight, tmp_path_factory.mktemp("cov")


def _report(path: Path, plan_path: Path | None = None) -> tuple[CoverageReport, SurveyPlan]:
    log = read_logs([path])
    plan = parse_plan(log.plans[0], "attached")
    return assess_coverage(log, plan), plan


def test_full_run_has_no_gap_and_matches_the_plan(reach: sf.Reach, flown: tuple[sf.Plan, sf.Flight, Path]) -> None:
    plan, flight, d = flown
    rep, _ = _report(sf.write_mcap(d / "full.mcap", reach, plan, flight))
    assert rep.gaps == ()
    assert rep.achieved_pct_of_planned is not None and rep.achieved_pct_of_planned > 97.0
    assert all(ln.status == "sounded" for ln in rep.lines)


@pytest.mark.parametrize("how", ["silent", "invalid"])
def test_a_line_flown_with_the_sounder_off_is_found(
    reach: sf.Reach, flown: tuple[sf.Plan, sf.Flight, Path], how: str
) -> None:
    plan, flight, d = flown
    kw = {"silent_lines": [SILENT]} if how == "silent" else {"invalid_lines": [SILENT]}
    rep, _ = _report(sf.write_mcap(d / f"{how}.mcap", reach, plan, flight, **kw))  # type: ignore[arg-type]
    status = {ln.id: ln.status for ln in rep.lines}
    assert status.pop(SILENT) == "sonar_off"
    assert set(status.values()) == {"sounded"}
    assert len(rep.gaps) == 1 and rep.gaps[0].lines == (SILENT,)
    # The gap is the silent line's swath: its length times the footprint, less the
    # ends where the turns were sounded.
    line_len = plan.lines_local[SILENT].length
    assert 0.85 * line_len * 10.0 <= rep.gaps[0].area_m2 <= 1.05 * line_len * 10.0
    gap_local = reach.proj.geometry_to_local(rep.frame.geometry_to_lonlat(rep.gaps[0].geometry_xy))
    assert gap_local.buffer(1.0).contains(plan.lines_local[SILENT].interpolate(0.5, normalized=True))
    assert rep.to_dict()["lines_sonar_off"] == [SILENT]


def test_fill_plans_exactly_the_silent_line_and_reflying_it_closes_the_gap(
    reach: sf.Reach, flown: tuple[sf.Plan, sf.Flight, Path]
) -> None:
    plan, flight, d = flown
    run = sf.write_mcap(d / "gap.mcap", reach, plan, flight, silent_lines=[SILENT])
    rep, splan = _report(run)
    start = rep.frame.to_xy(*splan.start_lonlat)
    route = plan_fill(rep, splan, start_xy=(float(start[0]), float(start[1])))
    written = fill_plan(splan, route, rep.frame, route_metrics(route, rep.water_xy, 10.0), source_logs=[str(run)])
    doc = json.loads(planfile.dumps(written))
    gaps = parse_plan(json.dumps(doc), "gaps.plan")
    # Exactly one line, on the silent line, covering it end to end.
    assert [s.source_line for s in route.stretches] == [SILENT]
    assert len(gaps.lines) == 1
    glon_lat = gaps.line_geometry_wgs84(gaps.lines[0])
    g_local = reach.proj.geometry_to_local(glon_lat)
    target = plan.lines_local[SILENT]
    assert g_local.hausdorff_distance(target) < 5.0
    assert g_local.length >= 0.97 * target.length
    # Valid like any other plan: every item on the water, roles per the contract.
    water = reach.water_local
    pts = np.column_stack(reach.proj.to_local(gaps.lon, gaps.lat))
    assert shapely.contains_xy(water, pts[:, 0], pts[:, 1]).all()
    assert gaps.roles[0] == "transit" and set(gaps.roles) <= {"survey", "turn", "transit"}
    line = gaps.lines[0]
    assert all(r == "survey" for r in gaps.roles[line.first_item + 1 : line.last_item + 1])
    assert doc["mission"]["firmwareType"] == 3 and doc["mission"]["vehicleType"] == 11
    assert all(it["command"] == 16 and it["frame"] == 3 for it in doc["mission"]["items"])
    # Fly the gap plan and read both logs: nothing left to fill.
    gplan = sf.Plan(doc, pts, [None if i.get("line") is None else i["line"] for i in doc["riverine"]["items"]])
    refly = sf.write_mcap(d / "refly.mcap", reach, gplan, sf.fly(reach, gplan, seed=9, t0_ns=sf.T0_NS + 3600 * 10**9))
    log = read_logs([run, refly])
    after = assess_coverage(log, splan)
    assert after.gaps == ()
    assert all(ln.status == "sounded" for ln in after.lines)


def test_fill_orders_several_gaps_from_the_start(reach: sf.Reach, flown: tuple[sf.Plan, sf.Flight, Path]) -> None:
    plan, flight, d = flown
    run = sf.write_mcap(d / "two.mcap", reach, plan, flight, silent_lines=[1, 3])
    rep, splan = _report(run)
    # Start at the downstream end, near line 3's far end.
    end = plan.lines_local[3].coords[-1] if plan.lines_local[3].coords[-1][0] > 300 else plan.lines_local[3].coords[0]
    lon, lat = reach.proj.to_wgs84(end[0], end[1])
    sx, sy = rep.frame.to_xy(float(lon), float(lat))
    route = plan_fill(rep, splan, start_xy=(float(sx), float(sy)))
    assert sorted(s.source_line for s in route.stretches) == [1, 3]
    assert route.stretches[0].source_line == 3
    # Entering line 3 where the boat is: the first transit is short.
    assert np.hypot(*(route.stretches[0].coords[0] - (sx, sy))) < 10.0
    # Between the lines, the boat crosses at the far end rather than flying back.
    assert route.transit_m < 60.0


def test_exact_order_is_optimal_over_all_orders_and_directions() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        pts = rng.uniform(0, 100, (2 * n + 1, 2))
        d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))

        def cost(seq: list[tuple[int, bool]], d: np.ndarray = d) -> float:
            node, total = 0, 0.0
            for k, rev in seq:
                a, b = (2 + 2 * k, 1 + 2 * k) if rev else (1 + 2 * k, 2 + 2 * k)
                total += d[node, a]
                node = b
            return total

        brute = min(
            cost(list(zip(perm, dirs, strict=True)))
            for perm in itertools.permutations(range(n))
            for dirs in itertools.product([False, True], repeat=n)
        )
        got = _order(d, n)
        assert sorted(k for k, _ in got) == list(range(n))
        assert cost(got) == pytest.approx(brute)


def test_transits_stay_on_the_water_round_a_bend(reach: sf.Reach) -> None:
    water = reach.water_local
    router = WaterRouter(water, margin_m=5.0)
    # Two points near the inner bank of a bend: the straight line crosses the point bar.
    a = np.array([20.0, 40 * np.sin(2 * np.pi * 20 / 400) - 25.0])
    b = np.array([180.0, 40 * np.sin(2 * np.pi * 180 / 400) - 25.0])
    assert not water.contains(LineString([a, b]))
    dist, pred, allp = router.distances(np.vstack([a, b]))
    path = router.path(pred, allp, 0, 1)
    assert water.buffer(1e-6).contains(LineString(path))
    assert dist[0, 1] == pytest.approx(LineString(path).length)
    assert Point(path[0]).distance(Point(a)) < 1e-9


def test_an_aborted_run_leaves_the_unflown_lines_to_fill(
    reach: sf.Reach, flown: tuple[sf.Plan, sf.Flight, Path]
) -> None:
    plan, flight, d = flown
    # The run stops for good at the end of line 2: lines 3 and 4 were never flown.
    stop = int(np.flatnonzero(flight.line == 2)[-1])
    cut = sf.Flight(
        flight.t_ns[:stop], flight.x[:stop], flight.y[:stop], flight.depth_m[:stop], flight.valid[:stop],
        flight.line[:stop], flight.fix_t_ns[flight.fix_t_ns <= flight.t_ns[stop]],
        flight.fix_x[flight.fix_t_ns <= flight.t_ns[stop]], flight.fix_y[flight.fix_t_ns <= flight.t_ns[stop]],
    )
    rep, splan = _report(sf.write_mcap(d / "aborted.mcap", reach, plan, cut))
    status = {ln.id: ln.status for ln in rep.lines}
    assert status == {0: "sounded", 1: "sounded", 2: "sounded", 3: "not_flown", 4: "not_flown"}
    # From where the boat stopped, line 3 first (it is next to the boat), then line 4.
    bx, by = rep.frame.to_xy(*reach.proj.to_wgs84(cut.x[-1], cut.y[-1]))
    route = plan_fill(rep, splan, start_xy=(float(bx), float(by)))
    assert [s.source_line for s in route.stretches] == [3, 4]
    assert route.transit_m < 40.0
