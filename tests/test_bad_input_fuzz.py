"""Issue 28: hostile plan files and maps never raise anything but a named bad-input error.

Hypothesis mutates a real plan file (values, types, nesting, missing keys) and builds
GeoJSON maps from hostile coordinates; the readers behind ``metrics``, ``mission load``
and ``plan`` must answer with a ``MissionsError`` (exit 2 with file and field) or
succeed, never another exception (a traceback for the user). Bounded for the suite;
``RIVERINE_FUZZ_EXAMPLES=N`` runs more (the two-minute run in the issue's report).
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from missions.errors import MissionsError

RHINE = Path(__file__).parent / "data" / "rivers" / "rhine_ketsch_mannheim_de.geojson"
EXAMPLES = int(os.environ.get("RIVERINE_FUZZ_EXAMPLES", "150"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize="RIVERINE_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])

_PLAN: dict[str, Any] = {}


def base_plan(tmp: Path) -> dict[str, Any]:
    if not _PLAN:
        from onboard.cli.main import main

        out = tmp / "base.plan"
        assert main(["plan", str(RHINE), "--pattern", "lcover", "--spacing", "60", "-o", str(out)]) == 0
        _PLAN.update(json.loads(out.read_text()))
    return copy.deepcopy(_PLAN)


hostile_numbers = st.sampled_from([math.nan, math.inf, -math.inf, -5.0, 0.0, -0.0, 1e308, -1e308, 1e-300,
                                   2**63, -(2**63), 181.0, -91.0, 1e9])
scalars = st.one_of(hostile_numbers, st.floats(allow_nan=True, allow_infinity=True), st.integers(),
                    st.booleans(), st.none(), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                        st.dictionaries(st.text(max_size=4), inner, max_size=3)),
                      max_leaves=8)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k == "items" and isinstance(v, list) and len(v) > 3:
                v = v[:3]  # the first few items stand for all
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            out += _paths(v, (*prefix, i))
    return out


def _mutate(doc: Any, path: tuple[Any, ...], action: str, value: Any) -> Any:
    if not path:
        return value
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if action == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
    elif action == "nest":
        parent[path[-1]] = [[[[parent[path[-1]]]]]]
    else:
        parent[path[-1]] = value
    return doc


@pytest.fixture(scope="module")
def plan_paths(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[Any, ...]]]:
    d = tmp_path_factory.mktemp("fuzz")
    return d, _paths(base_plan(d))


@pytest.mark.timeout(170)
@FUZZ
@given(data=st.data())
def test_hostile_plan_files_are_bad_input_or_fine(
        plan_paths: tuple[Path, list[tuple[Any, ...]]], data: st.DataObject) -> None:
    from missions.service import plan_metrics
    from onboard.cli.mission import _checked_plan

    d, paths = plan_paths
    doc = base_plan(d)
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        path = data.draw(st.sampled_from(paths), label="path")
        action = data.draw(st.sampled_from(["set", "set", "delete", "nest"]), label="action")
        try:
            doc = _mutate(doc, path, action, data.draw(values, label="value"))
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed or replaced the parent: nothing to change
    f = d / "fuzz.plan"
    f.write_text(json.dumps(doc, allow_nan=True))
    text = f.read_text()
    for check in (lambda: plan_metrics(f, None), lambda: _checked_plan(f, text)):
        try:
            check()
        except MissionsError as err:
            assert err.exit_code == 2, err
            assert str(f) in str(err), err


coords = st.one_of(st.floats(-181, 181), hostile_numbers)
rings = st.lists(st.lists(coords, min_size=2, max_size=3), min_size=0, max_size=8).map(
    lambda r: [*r, r[0]] if r else r)


@pytest.mark.timeout(170)
@FUZZ
@given(data=st.data())
def test_hostile_maps_are_bad_input_or_fine(tmp_path: Path, data: st.DataObject) -> None:
    from missions.river.maps import load_map

    kind = data.draw(st.sampled_from(["Polygon", "MultiPolygon", "box"]), label="kind")
    if kind == "box":  # a plausible reach with one hostile corner or a wrap across 180°
        lon = data.draw(st.sampled_from([8.0, 179.999, -179.999, -80.0]), label="lon")
        lat = data.draw(st.sampled_from([49.0, -17.0, 89.99]), label="lat")
        ring = [[lon, lat], [lon + 0.002, lat], [lon + 0.002, lat + 0.0005], [lon, lat + 0.0005], [lon, lat]]
        k = data.draw(st.integers(0, 3), label="corner")
        ring[k] = [data.draw(coords, label="x"), data.draw(coords, label="y")]
        ring[-1] = ring[0]
        geometry: dict[str, Any] = {"type": "Polygon", "coordinates": [ring]}
    elif kind == "Polygon":
        geometry = {"type": "Polygon", "coordinates": data.draw(st.lists(rings, min_size=1, max_size=2), label="r")}
    else:
        geometry = {"type": "MultiPolygon",
                    "coordinates": data.draw(st.lists(st.lists(rings, min_size=1, max_size=2), max_size=3),
                                             label="r")}
    m = tmp_path / "m.geojson"
    m.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": geometry}, allow_nan=True))
    try:
        load_map(m)
    except MissionsError as err:
        assert err.exit_code == 2, err
        assert str(m) in str(err), err


@pytest.mark.timeout(170)
@FUZZ
@given(doc=st.one_of(values, st.fixed_dictionaries(
    {"type": st.sampled_from(["FeatureCollection", "Feature", "Polygon", "MultiPolygon", "Point"])},
    optional={"features": st.one_of(values, st.lists(values, max_size=3)), "properties": values,
              "geometry": values, "coordinates": values})))
def test_hostile_geojson_documents_are_bad_input_or_fine(tmp_path: Path, doc: Any) -> None:
    from missions.river.maps import load_map

    m = tmp_path / "doc.geojson"
    m.write_text(json.dumps(doc, allow_nan=True))
    try:
        load_map(m)
    except MissionsError as err:
        assert err.exit_code == 2, err
        assert str(m) in str(err), err
