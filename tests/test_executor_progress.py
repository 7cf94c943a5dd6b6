"""Progress, the resume point after an interruption, and the atomic mission record."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from executor_plans import write_plan
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.shared.fileio import OutputError, atomic_write
from missions.plans.planfile import Plan
from onboard.common.config import load_config
from onboard.common.errors import ConfigError
from onboard.executor import load_plan
from onboard.executor.progress import along_path_m, compute_progress, resume_point
from onboard.executor.state import MissionRecord, StateStore


@pytest.fixture(scope="module")
def plan(tmp_path_factory: pytest.TempPathFactory) -> Plan:
    # Lines of 280 m with vertices every 50 m (6 legs of 46.7 m each), 20 m apart.
    return load_plan(write_plan(tmp_path_factory.mktemp("p") / "p.plan", vertex_step_m=50.0))


def test_along_path_projects_onto_the_current_leg(plan: Plan) -> None:
    k = 3
    ax, ay = plan.xy[k - 1]
    bx, by = plan.xy[k]
    mx, my = (ax + bx) / 2, (ay + by) / 2 + 5.0  # 5 m off the line, half way
    assert along_path_m(plan, k, mx, my) == pytest.approx((plan.cum_m[k - 1] + plan.cum_m[k]) / 2, abs=0.01)
    # Behind the leg's start clamps to its start, beyond its end to its end.
    assert along_path_m(plan, k, ax - (bx - ax), ay) == pytest.approx(plan.cum_m[k - 1])
    assert along_path_m(plan, k, bx + (bx - ax), by) == pytest.approx(plan.cum_m[k])


def test_progress_distances_and_eta(plan: Plan) -> None:
    total = plan.total_length_m
    p = compute_progress(plan, 4, 3, 300.0, 2.0)
    assert p.distance_done_m == 300.0 and p.distance_left_m == pytest.approx(total - 300.0)
    assert p.eta_s == pytest.approx((total - 300.0) / 2.0)
    assert p.role == "survey" and p.line == plan.items[4].line
    assert p.items_reached == 4 and p.total_items == len(plan.items)
    # Stopped: ETA from the plan's cruise speed, not infinity.
    assert compute_progress(plan, 4, 3, 300.0, 0.0).eta_s == pytest.approx((total - 300.0) / 2.0)
    done = compute_progress(plan, None, len(plan.items) - 1, total, 2.0, complete=True)
    assert done.distance_left_m == 0.0 and done.eta_s == 0.0


def test_resume_mid_line_rewinds_to_a_vertex_at_least_rewind_m_back(plan: Plan) -> None:
    line = plan.lines[1]
    k = line.first_item + 4  # heading to the 4th vertex of line 1
    mid = (plan.cum_m[k - 1] + plan.cum_m[k]) / 2
    rp = resume_point(plan, k, mid, rewind_m=10.0)
    # Half a 46.7 m leg done (23.3 m) > 10 m: the leg's own start vertex is enough.
    assert rp.index == k - 1 and rp.line == line.id
    assert rp.rewind_m == pytest.approx(mid - plan.cum_m[k - 1])
    rp = resume_point(plan, k, mid, rewind_m=30.0)
    assert rp.index == k - 2 and rp.rewind_m >= 30.0
    # Never before the line's start.
    rp = resume_point(plan, k, mid, rewind_m=1e6)
    assert rp.index == line.first_item


def test_resume_in_a_turn_refies_the_turn(plan: Plan) -> None:
    turn = plan.lines[1].first_item
    assert plan.items[turn].role == "turn"
    rp = resume_point(plan, turn, float(plan.cum_m[turn - 1]) + 3.0, rewind_m=15.0)
    assert rp.index == turn and rp.line is None and rp.rewind_m == 0.0


@settings(max_examples=200, deadline=None)
@given(k=st.integers(1, 10_000), frac=st.floats(0.0, 1.0), rewind=st.floats(0.0, 500.0))
def test_resume_point_never_leaves_a_gap(plan: Plan, k: int, frac: float, rewind: float) -> None:
    k = k % len(plan.items)
    if k == 0:
        return
    along = float(plan.cum_m[k - 1] + frac * (plan.cum_m[k] - plan.cum_m[k - 1]))
    rp = resume_point(plan, k, along, rewind)
    line = plan.line_of_item(k)
    if line is None or k <= line.first_item:
        # Turns and transits carry no survey data: re-fly the leg to its target.
        assert rp.index == k
    else:
        # On a line the boat re-flies from the re-seated item: at or before the recorded
        # point, on the same line, at least `rewind` back unless clamped to the line's start.
        assert plan.cum_m[rp.index] <= along + 1e-6
        assert line.first_item <= rp.index < k
        assert rp.rewind_m >= min(rewind, along - plan.cum_m[line.first_item]) - 1e-6


def test_atomic_write_keeps_old_file_when_interrupted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "executor" / "mission.json"
    atomic_write(target, b"old", make_dirs=True)

    def boom(fd: int) -> None:
        raise OSError(5, "I/O error")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OutputError, match="mission.json"):
        atomic_write(target, b"new and longer")
    assert target.read_bytes() == b"old"
    assert [p.name for p in target.parent.iterdir()] == ["mission.json"]  # no temp left behind


def test_record_round_trip_and_garbage(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    assert store.load() is None
    rec = MissionRecord("ab" * 32, "x.plan", 12, "r1", state="running", current_index=5, along_m=123.4)
    store.save(rec)
    assert store.load() == rec
    store.record_path.write_text("{ truncated")
    assert store.load() is None
    store.record_path.write_text(json.dumps({"version": 99}))
    assert store.load() is None


def test_config_rejects_bad_values() -> None:
    def load(values: dict[str, object]) -> object:
        return load_config(None, environ={}, use_default_path=False, values=values)

    assert load({"executor.resume_rewind_m": 5}).executor.resume_rewind_m == 5.0  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match="mission.pause = 'drift'"):
        load({"mission.pause": "drift"})
    with pytest.raises(ConfigError, match="executor.speed = 3 .*unknown key"):
        load({"executor.speed": 3})
    with pytest.raises(ConfigError, match="executor.resume_rewind_m = -1 .*expected a number >= 0"):
        load({"executor.resume_rewind_m": -1})
    with pytest.raises(ConfigError, match="executor.pause_mode = 'hold' .*set mission.pause instead"):
        load({"executor.pause_mode": "hold"})
