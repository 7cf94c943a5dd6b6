"""Plans longer than the autopilot's capacity are split into legs that end at line ends."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from missions.errors import PlanFileError
from missions.plans.planfile import (
    Plan,
    PlanItem,
    dumps,
    from_json,
    read_plan,
    split_legs,
    survey_lines,
    write_plan,
)


def _long_plan(lines: int = 40, per_line: int = 9, capacity: int = 50) -> Plan:
    """``lines`` survey lines of ``per_line`` legs each, joined by one-item turns."""
    items: list[PlanItem] = [PlanItem(37.0, -80.0, "transit", None)]
    for ln in range(lines):
        for k in range(per_line):
            items.append(PlanItem(37.0 + 1e-4 * k, -80.0 + 1e-4 * ln, "survey", ln))
        items.append(PlanItem(37.0 + 1e-4 * per_line, -80.0 + 1e-4 * (ln + 0.5), "turn", None))
    legs_m = [0.0] + [10.0] * (len(items) - 1)
    its = tuple(items)
    return Plan(
        items=its, pattern="lcover",
        parameters={"spacing_m": 10.0, "footprint_m": 10.0, "margin_m": 3.0,
                    "start_lonlat": [-80.0, 37.0], "end_lonlat": None, "end_behaviour": "far_end"},
        map={"source": "x.geojson"}, metrics={}, fence_inclusion=(), fence_exclusion=(),
        home=(37.0, -80.0), lines=survey_lines(its, legs_m), capacity=capacity,
    )


def test_legs_fit_the_capacity_and_end_at_line_ends(tmp_path: Path) -> None:
    plan = _long_plan()
    assert len(plan.items) == 401
    line_ends = {ln.last_item for ln in plan.lines}
    # Every item in exactly one leg, in order.
    assert [i for lg in plan.legs for i in range(lg.first_item, lg.last_item + 1)] == list(range(len(plan.items)))
    for lg in plan.legs:
        assert lg.last_item - lg.first_item + 1 <= plan.capacity - 1  # home takes seq 0
    for lg in plan.legs[:-1]:
        assert lg.last_item in line_ends and lg.ends_at == "line_end"
    assert plan.legs[-1].ends_at == "plan_end"
    assert len(plan.legs) == 10  # 49 items a leg at most, cut at the last line end that fits (item 39)
    p = tmp_path / "long.plan"
    write_plan(p, plan)
    doc = json.loads(p.read_text())
    assert doc["riverine"]["capacity"] == 50
    assert doc["riverine"]["legs"][0] == {"first_item": 0, "last_item": 39, "ends_at": "line_end"}
    assert read_plan(p) == plan


def test_a_plan_that_fits_is_one_leg() -> None:
    plan = _long_plan(lines=3, capacity=724)
    assert [(lg.first_item, lg.last_item) for lg in plan.legs] == [(0, len(plan.items) - 1)]


def test_a_line_longer_than_a_leg_is_cut_mid_line() -> None:
    plan = _long_plan(lines=2, per_line=30, capacity=20)
    assert all(lg.last_item - lg.first_item + 1 <= 19 for lg in plan.legs)
    assert "mid_line" in {lg.ends_at for lg in plan.legs}


def test_old_plans_without_legs_still_read() -> None:
    doc = json.loads(dumps(_long_plan(capacity=724)))
    del doc["riverine"]["legs"], doc["riverine"]["capacity"]
    plan = from_json(doc, "old.plan")
    assert plan.capacity == 724
    assert [(lg.first_item, lg.last_item) for lg in plan.legs] == [(0, 400)]


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["riverine"]["legs"][1].update(first_item=3), "riverine.legs[1].first_item"),
        (lambda d: d["riverine"]["legs"][0].update(last_item=10_000), "riverine.legs[0].last_item"),
        (lambda d: d["riverine"]["legs"].pop(), "riverine.legs"),
        (lambda d: d["riverine"].update(capacity=10), "riverine.legs[0]"),
        (lambda d: d["riverine"].update(capacity="big"), "riverine.capacity"),
        (lambda d: d["riverine"]["legs"][0].update(ends_at="somewhere"), "riverine.legs[0].ends_at"),
    ],
)
def test_bad_legs_are_named(mutate: object, field: str) -> None:
    doc = json.loads(dumps(_long_plan()))
    mutate(doc)  # type: ignore[operator]
    with pytest.raises(PlanFileError) as e:
        from_json(doc, "x.plan")
    assert f"x.plan: {field}:" in str(e.value)


def test_split_rejects_a_capacity_without_room() -> None:
    plan = _long_plan(lines=1)
    with pytest.raises(ValueError, match="capacity 1"):
        split_legs(plan.items, plan.lines, 1)
