"""``riverine metrics`` on plans edited by hand or a script (issue 16, point 5).

Items 55 km from the geofence or a waypoint 700 m inland are named as warnings
(the figures alone looked normal); an unknown format version is refused (exit 2).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from rivercrops import write_crop
from shapely.geometry import Point

from missions.river.geo import LocalProjection
from onboard.cli.main import main

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("metrics")
    mp = write_crop("rhine_ketsch_mannheim_de", d / "rhine_crop.geojson")
    plan = d / "r.plan"
    assert main(["plan", str(mp), "--pattern", "lcover", "--spacing", "20", "-o", str(plan)]) == 0
    return plan, mp


def _edited(src: Path, dst: Path, edit: Any) -> Path:
    doc = json.loads(src.read_text())
    edit(doc)
    dst.write_text(json.dumps(doc))
    return dst


def _move(doc: dict[str, Any], k: int, lat: float, lon: float) -> None:
    doc["mission"]["items"][k]["params"][4:6] = [lat, lon]


def _warnings(capsys: pytest.CaptureFixture[str], *argv: str) -> list[str]:
    assert main(["metrics", *argv]) == 0
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warning:")]


def test_a_clean_plan_has_no_position_warnings(planned: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    plan, mp = planned
    assert not [w for w in _warnings(capsys, str(plan), "--map", str(mp)) if "outside" in w]


def test_items_far_outside_the_geofence_are_named(planned: tuple[Path, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    plan, _ = planned
    doc = json.loads(plan.read_text())
    lat, lon = doc["mission"]["items"][5]["params"][4:6]
    proj = LocalProjection(lon, lat)
    far_lon, far_lat = proj.to_wgs84(55_000.0, 0.0)  # 55 km east
    p = _edited(plan, tmp_path / "far.plan", lambda d: _move(d, 5, float(far_lat), float(far_lon)))
    warns = _warnings(capsys, str(p))
    assert any(re.search(r"item 6 is 5\d\.\d km outside the plan's geofence", w) for w in warns), warns


def test_a_waypoint_inland_is_named_ashore(planned: tuple[Path, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    plan, mp = planned
    water = shapely.geometry.shape(json.loads(mp.read_text())["geometry"])
    proj = LocalProjection.around(water)
    local = proj.geometry_to_local(water)
    # A point of the bank-side land 700 m from the water.
    x0, y0, x1, y1 = local.bounds
    xs, ys = np.meshgrid(np.linspace(x0 - 800, x1 + 800, 120), np.linspace(y0 - 800, y1 + 800, 120))
    cands = [(x, y) for x, y in zip(xs.ravel(), ys.ravel(), strict=True)
             if 680 < local.distance(Point(x, y)) < 720]
    x, y = cands[len(cands) // 2]
    lon, lat = proj.to_wgs84(x, y)
    p = _edited(plan, tmp_path / "inland.plan", lambda d: _move(d, 7, float(lat), float(lon)))
    warns = _warnings(capsys, str(p), "--map", str(mp))
    assert any(re.search(r"item 8 is (69\d|70\d|71\d) m outside the water of rhine_crop.geojson \(ashore\)", w)
               for w in warns), warns


def test_unknown_format_versions_are_refused(planned: tuple[Path, Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    plan, _ = planned
    for field, edit in (("version", lambda d: d.update(version=99)),
                        ("mission.version", lambda d: d["mission"].update(version=99))):
        p = _edited(plan, tmp_path / "v99.plan", edit)
        assert main(["metrics", str(p)]) == 2
        err = capsys.readouterr().err
        assert f"v99.plan: {field}: format version 99 is not known" in err, err
