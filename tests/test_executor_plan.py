"""Plan validation: every kind of bad plan is rejected with a message naming file, field, value."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from executor_plans import make_plan_doc, write_plan

from missions.river.geo import LocalProjection
from onboard.executor import PlanRejected, load_plan
from onboard.executor.plan import parse_plan
from onboard.executor.upload import compare_missions, fence_items, mission_items

Doc = dict[str, Any]


def test_good_plan_loads_with_geometry(tmp_path: Path) -> None:
    p = write_plan(tmp_path / "ok.plan", island=False)
    plan = load_plan(p)
    assert len(plan.items) == len(json.loads(p.read_text())["mission"]["items"])
    assert mission_items(plan)[1].seq == 1  # item 0 goes at seq 1 (home is seq 0)
    assert plan.lines[0].first_item == 0
    # Lines are 280 m long at 20 m spacing: path = lines + turns between them.
    n_lines = len(plan.lines)
    assert plan.total_length_m == pytest.approx(n_lines * 280.0 + (n_lines - 1) * 20.0, rel=1e-3)


def test_mission_items_put_home_at_seq0_and_waypoints_from_seq1(tmp_path: Path) -> None:
    plan = load_plan(write_plan(tmp_path / "ok.plan"))
    items = mission_items(plan)
    assert [it.seq for it in items] == list(range(len(plan.items) + 1))
    assert items[0].current == 1 and all(it.current == 0 for it in items[1:])
    assert items[1].x == round(plan.items[0].lat * 1e7) and items[1].y == round(plan.items[0].lon * 1e7)
    assert all(it.command == 16 and it.frame == 3 for it in items[1:])
    assert compare_missions(items, items) == []
    # A read-back with one coordinate changed is caught; seq 0 (home) is ignored.
    bad = [*items[:3], _with(items[3], x=items[3].x + 1), *items[4:]]
    assert compare_missions(items, bad) and "seq 3" in compare_missions(items, bad)[0]
    assert compare_missions(items, [_with(items[0], x=0), *items[1:]]) == []
    assert compare_missions(items, items[:-1])


def _with(item: Any, **kw: Any) -> Any:
    d = {f: getattr(item, f) for f in item.__slots__}
    d.update(kw)
    return type(item)(**d)


def test_fence_items_count_and_types(tmp_path: Path) -> None:
    plan = load_plan(write_plan(tmp_path / "i.plan", island=True))
    fence = fence_items(plan)
    assert len(fence) == 4 + 4
    assert [f.command for f in fence] == [5001] * 4 + [5002] * 4
    assert all(f.mission_type == 1 and f.param1 == 4 for f in fence)


def _move_item(doc: Doc, k: int, x: float, y: float) -> None:
    proj = LocalProjection(8.69, 49.41)
    lon, lat = proj.to_wgs84(x, y)
    doc["mission"]["items"][k]["params"][4] = float(lat)
    doc["mission"]["items"][k]["params"][5] = float(lon)


def _set(path: str, value: Any) -> Callable[[Doc], None]:
    def f(doc: Doc) -> None:
        keys = path.split(".")
        d = doc
        for key in keys[:-1]:
            d = d[int(key)] if key.isdigit() else d[key]
        last = keys[-1]
        if value is _DELETE:
            del d[last]
        else:
            d[int(last) if last.isdigit() else last] = value

    return f


_DELETE = object()


def _too_many(doc: Doc) -> None:
    items = doc["mission"]["items"]
    roles = doc["riverine"]["items"]
    while len(items) < 730:
        items.append(copy.deepcopy(items[-1]))
        roles.append(copy.deepcopy(roles[-1]))


def _leg_across_island(doc: Doc) -> None:
    # Both ends in water, the straight leg between them crosses the island.
    _move_item(doc, 0, 100.0, 40.0)
    _move_item(doc, 1, 200.0, 40.0)


BAD: list[tuple[str, Callable[[Doc], None], str]] = [
    ("file type", _set("fileType", "Mission"), "fileType"),
    ("mission version", _set("mission.version", 1), "mission.version"),
    ("firmware", _set("mission.firmwareType", 12), "mission.firmwareType"),
    ("vehicle type", _set("mission.vehicleType", 2), "mission.vehicleType"),
    ("riverine block not an object", _set("riverine", 5), "riverine"),  # none at all: tests/test_bare_plans.py
    ("format version", _set("riverine.format_version", 99), "riverine.format_version"),
    ("empty mission", _set("mission.items", []), "mission.items"),
    ("command", _set("mission.items.2.command", 21), "mission.items[2].command"),
    ("frame", _set("mission.items.2.frame", 0), "mission.items[2].frame"),
    ("latitude not a number", _set("mission.items.2.params.4", None), "mission.items[2].params"),
    ("null island", _set("mission.items.2.params", [0, 0, 0, None, 0.0, 0.0, 0]), "mission.items[2]"),
    ("roles short", lambda d: d["riverine"]["items"].pop(), "riverine.items"),
    ("bad role", _set("riverine.items.3.role", "loop"), "riverine.items[3].role"),
    ("survey without line", _set("riverine.items.3.line", None), "riverine.items[3].line"),
    ("line range", _set("riverine.lines.0.last_item", 999), "riverine.lines[0]"),
    ("no geofence", _set("geoFence", _DELETE), "geoFence"),
    ("no inclusion", _set("geoFence.polygons.0.inclusion", False), "geoFence.polygons"),
    ("waypoint on land", lambda d: _move_item(d, 4, 150.0, 120.0), "mission.items[4]"),
    ("waypoint on the island", lambda d: _move_item(d, 4, 150.0, 40.0), "mission.items[4]"),
    ("leg across the island", _leg_across_island, "mission.items[1]"),
]


@pytest.mark.parametrize(("name", "mutate", "field"), BAD, ids=[b[0] for b in BAD])
def test_bad_plans_are_rejected_naming_the_field(
    tmp_path: Path, name: str, mutate: Callable[[Doc], None], field: str
) -> None:
    doc = make_plan_doc(island=True)
    mutate(doc)
    path = write_plan(tmp_path / "bad.plan", doc)
    with pytest.raises(PlanRejected) as info:
        load_plan(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    assert field in msg, msg
    assert info.value.exit_code == 2


def test_not_json_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "broken.plan"
    p.write_text('{"fileType": "Plan", ')
    with pytest.raises(PlanRejected, match="broken.plan: line 1: not JSON"):
        load_plan(p)
    with pytest.raises(PlanRejected, match="nope.plan: file: does not exist"):
        load_plan(tmp_path / "nope.plan")


def test_a_plan_longer_than_the_autopilot_holds_is_split_into_legs_at_line_ends() -> None:
    doc = make_plan_doc()
    _too_many(doc)  # 730 items: more than a 724-item autopilot holds
    n = len(doc["mission"]["items"])
    plan = parse_plan(json.dumps(doc), max_items=724)
    assert plan.legs[0].first_item == 0 and plan.legs[-1].last_item == n - 1
    assert all(lg.last_item - lg.first_item + 1 <= 723 for lg in plan.legs) and len(plan.legs) == 2
    assert all(b.first_item == a.last_item + 1 for a, b in zip(plan.legs, plan.legs[1:], strict=False))
    ends = {ln.last_item for ln in plan.lines}
    assert all(lg.last_item in ends for lg in plan.legs[:-1]) or plan.legs[0].ends_at == "mid_line"
    # A file without legs is split for the autopilot it is flown on, not for the default 724.
    assert [(lg.first_item, lg.last_item) for lg in parse_plan(json.dumps(doc), max_items=1000).legs] == [
        (0, n - 1)]
    # A plan that fits is one leg; the plan file's own legs are used when they fit.
    small = make_plan_doc()
    k = len(small["mission"]["items"])
    assert [(lg.first_item, lg.last_item) for lg in parse_plan(json.dumps(small)).legs] == [(0, k - 1)]
    first_end = small["riverine"]["lines"][0]["last_item"]
    small["riverine"]["legs"] = [{"first_item": 0, "last_item": first_end, "ends_at": "line_end"},
                                 {"first_item": first_end + 1, "last_item": k - 1, "ends_at": "plan_end"}]
    legs = parse_plan(json.dumps(small), max_items=k + 1).legs
    assert [(lg.first_item, lg.last_item) for lg in legs] == [(0, first_end), (first_end + 1, k - 1)]
    # ... and re-split for an autopilot smaller than the one the file was made for.
    legs = parse_plan(json.dumps(small), max_items=3).legs
    assert all(lg.last_item - lg.first_item + 1 <= 2 for lg in legs)
    with pytest.raises(PlanRejected, match="no room beside home"):
        parse_plan(json.dumps(small), max_items=1)


def test_plans_written_by_the_planner_module_load(tmp_path: Path) -> None:
    from missions.plans.planfile import dumps, from_json

    doc = make_plan_doc(island=True)
    planner_plan = from_json(doc)
    p = tmp_path / "from_planner.plan"
    p.write_bytes(dumps(planner_plan))
    plan = load_plan(p)
    assert [(it.role, it.line) for it in plan.items] == [(it.role, it.line) for it in planner_plan.items]
    assert [(ln.id, ln.first_item, ln.last_item) for ln in plan.lines] == [
        (ln.id, ln.first_item, ln.last_item) for ln in planner_plan.lines
    ]
    assert len(plan.fence_exclusion) == 1


def test_waypoints_in_a_second_inclusion_polygon_are_inside(tmp_path: Path) -> None:
    # Two inclusion rings (a reach split at a weir, say): inside either one is inside.
    doc = make_plan_doc()
    proj = LocalProjection(8.69, 49.41)
    ring = []
    for x, y in ((300, 0), (600, 0), (600, 80), (300, 80)):
        lon, lat = proj.to_wgs84(x, y)
        ring.append([float(lat), float(lon)])
    doc["geoFence"]["polygons"].append({"version": 1, "inclusion": True, "polygon": ring})
    _move_item(doc, len(doc["mission"]["items"]) - 1, 450.0, 40.0)  # only in the second ring
    plan = load_plan(write_plan(tmp_path / "two.plan", doc))
    assert len(plan.fence_inclusion) == 2
    assert len(fence_items(plan)) == 8


@pytest.mark.timeout(120)
def test_a_plan_from_riverine_plan_passes_validation(tmp_path: Path) -> None:
    # The planner's own output on a real river: every item in the fence, every leg in
    # the water, within the default item limit.
    from onboard.cli.main import main

    river = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
    out = tmp_path / "rhine.plan"
    assert main(["plan", str(river), "--pattern", "tcover", "--spacing", "40", "-o", str(out)]) == 0
    plan = load_plan(out)
    assert 100 < len(plan.items) < 724
    assert plan.lines and all(plan.items[k].role == "survey" for ln in plan.lines
                              for k in range(ln.first_item + 1, ln.last_item + 1))
    assert mission_items(plan)[1].seq == 1


def test_a_fence_polygon_without_inclusion_is_water_for_the_executor_as_for_the_plan_reader(
        tmp_path: Path) -> None:
    """QGroundControl reads a polygon without ``inclusion`` as an inclusion polygon, and so
    does ``missions.plans.planfile``; the executor read it as an island, so a plan the planner's
    tools accept had its whole river turned into an island on the boat."""
    doc = make_plan_doc()
    for poly in doc["geoFence"]["polygons"]:
        if poly["inclusion"] is True:
            del poly["inclusion"]
    plan = load_plan(write_plan(tmp_path / "unmarked.plan", doc))
    assert len(plan.fence_inclusion) == 1 and plan.fence_exclusion == ()


#: The checks that are about the boat, not the file: only the executor (flyable_here) makes them.
FLYABLE_ONLY = {"no geofence", "no inclusion", "waypoint on land", "waypoint on the island",
                "leg across the island"}


@pytest.mark.parametrize(("name", "mutate", "field"), BAD, ids=[b[0] for b in BAD])
def test_the_laptop_and_the_boat_refuse_a_bad_file_with_the_same_words(
        name: str, mutate: Callable[[Doc], None], field: str) -> None:
    """One reader: what ``riverine metrics`` (missions.plans.planfile) says of a broken file is
    what ``riverine mission load`` (the executor) says; the boat adds only its own checks."""
    from missions.errors import PlanFileError
    from missions.plans.planfile import from_json

    doc = make_plan_doc(island=True)
    mutate(doc)
    with pytest.raises(PlanRejected) as boat:
        parse_plan(json.dumps(doc), source="bad.plan")
    if name in FLYABLE_ONLY:
        from_json(doc, "bad.plan")  # a readable file, for the laptop's tools
        return
    with pytest.raises(PlanFileError) as laptop:
        from_json(doc, "bad.plan")
    assert str(laptop.value) == str(boat.value) and field in str(boat.value)
