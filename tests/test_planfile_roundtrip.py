"""Plan files round-trip and the reader rejects contract violations by name."""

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
    survey_lines,
    write_plan,
)


def _plan() -> Plan:
    items = (
        PlanItem(37.0, -80.0, "transit", None),
        PlanItem(37.001, -80.0, "survey", 0),
        PlanItem(37.002, -80.0, "survey", 0),
        PlanItem(37.002, -80.0001, "turn", None),
        PlanItem(37.001, -80.0001, "survey", 1),
    )
    return Plan(
        items=items, pattern="lcover",
        parameters={"spacing_m": 10.0, "footprint_m": 10.0, "margin_m": 3.0,
                    "start_lonlat": [-80.0, 37.0], "end_lonlat": None, "end_behaviour": "far_end"},
        map={"source": "x.geojson", "sha256": "0" * 64, "kind": "polygon", "crs": "EPSG:4326",
             "attribution": None},
        metrics={"path_length_m": 300.0},
        fence_inclusion=(((37.0, -80.01), (37.01, -80.01), (37.01, -79.99)),),
        fence_exclusion=(((37.004, -80.001), (37.005, -80.001), (37.005, -80.0)),),
        home=(37.0, -80.0),
        lines=survey_lines(items, [0.0, 111.0, 111.0, 9.0, 111.0]),
    )


def test_round_trip(tmp_path: Path) -> None:
    plan = _plan()
    p = tmp_path / "a.plan"
    write_plan(p, plan)
    back = read_plan(p)
    assert back == plan
    doc = json.loads(p.read_text())
    assert doc["mission"]["firmwareType"] == 3 and doc["mission"]["vehicleType"] == 11
    assert doc["geoFence"]["polygons"][1]["inclusion"] is False
    # Line 0 starts at item 0 (its first leg ends at item 1) and ends at item 2.
    assert [(ln.id, ln.first_item, ln.last_item) for ln in plan.lines] == [(0, 0, 2), (1, 3, 4)]
    assert list(tmp_path.iterdir()) == [p]  # no temp files left behind


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(riverine=5), "riverine"),  # none at all is read: tests/test_bare_plans.py
        (lambda d: d["riverine"].update(pattern="spiral"), "riverine.pattern"),
        (lambda d: d["riverine"]["items"].pop(), "riverine.items"),
        (lambda d: d["riverine"]["items"][1].update(role="fly"), "riverine.items[1].role"),
        (lambda d: d["mission"]["items"][2].update(command=22), "mission.items[2].command"),
        (lambda d: d["mission"]["items"][0]["params"].__setitem__(4, 123.0), "mission.items[0].params"),
        (lambda d: d["riverine"].update(format_version=9), "riverine.format_version"),
    ],
)
def test_reader_names_the_bad_field(mutate: object, field: str) -> None:
    doc = json.loads(dumps(_plan()))
    mutate(doc)  # type: ignore[operator]
    with pytest.raises(PlanFileError) as info:
        from_json(doc, "x.plan")
    assert str(info.value).startswith(f"x.plan: {field}")
    assert info.value.exit_code == 2


def test_unreadable(tmp_path: Path) -> None:
    p = tmp_path / "b.plan"
    p.write_text("{not json")
    with pytest.raises(PlanFileError, match=r"b.plan: line 1: not JSON"):
        read_plan(p)
    with pytest.raises(PlanFileError, match="file: does not exist"):
        read_plan(tmp_path / "none.plan")
