"""``riverine plan`` / ``riverine metrics`` end to end, and bad input: exit 2, no files."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
from PIL import Image
from rivercrops import crop

from missions.plans.planfile import read_plan
from onboard.cli.main import main


@pytest.fixture(scope="module")
def reach(tmp_path_factory: pytest.TempPathFactory) -> Path:
    m = crop("rhine_ketsch_mannheim_de")
    p = tmp_path_factory.mktemp("map") / "rhine_crop.geojson"
    p.write_text(json.dumps({"type": "Feature", "properties": {
        "start_lonlat": list(m.start_lonlat), "end_lonlat": list(m.end_lonlat),
        "attribution": "© OpenStreetMap contributors, ODbL 1.0"},
        "geometry": shapely.geometry.mapping(m.water_wgs84)}))
    return p


def test_plan_writes_plan_preview_and_exports(reach: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.plan"
    args = ["plan", str(reach), "--pattern", "lcover", "--spacing", "20", "-o", str(out),
            "--preview", str(tmp_path / "r.png"), "--export", str(tmp_path / "r.waypoints"),
            "--export", str(tmp_path / "r.geojson"), "--export", str(tmp_path / "r.kml"), "--json"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    plan = read_plan(out)
    assert plan.pattern == "lcover" and plan.map["attribution"].startswith("©")
    assert summary["metrics"]["covered_reachable_pct"] >= 97.0
    assert plan.metrics["waypoints"] == len(plan.items)
    assert {it.role for it in plan.items} >= {"survey", "turn"}
    assert plan.lines and all(plan.items[ln.last_item].line == ln.id for ln in plan.lines)
    doc = json.loads(out.read_text())
    assert len(doc["riverine"]["items"]) == len(doc["mission"]["items"])
    wpl = (tmp_path / "r.waypoints").read_text().splitlines()
    assert wpl[0] == "QGC WPL 110" and len(wpl) == len(plan.items) + 2
    assert wpl[2].split("\t")[8] == f"{plan.items[0].lat:.8f}"
    gj = json.loads((tmp_path / "r.geojson").read_text())
    assert {f["properties"]["role"] for f in gj["features"]} >= {"survey", "turn"}
    assert {f["geometry"]["type"] for f in gj["features"]} == {"LineString"}
    marks = json.loads((tmp_path / "r.markers.geojson").read_text())
    assert [f["properties"]["role"] for f in marks["features"]] == ["start", "end"]
    assert str(tmp_path / "r.markers.geojson") in summary["outputs"]
    kml = ET.parse(tmp_path / "r.kml").getroot()
    assert kml.tag.endswith("kml")
    img = Image.open(tmp_path / "r.png")
    assert img.size[0] >= 1000 and np.asarray(img.convert("L")).std() > 5
    # metrics recomputed from the plan's own geofence agree with the plan's.
    assert main(["metrics", str(out), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)["metrics"]
    assert again["path_length_m"] == pytest.approx(plan.metrics["path_length_m"], rel=1e-3)
    assert again["covered_area_pct"] == pytest.approx(plan.metrics["covered_area_pct"], abs=0.5)
    assert main(["metrics", str(out), "--map", str(reach)]) == 0
    assert "covered" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--spacing", "0"], "spacing_m: 0.0: must be a positive number"),
        (["--spacing", "-3"], "spacing_m: -3.0"),
        (["--spacing", "900"], "spacing_m: 900 m is wider than the river"),
        (["--spacing", "10", "--start", "8.0,49.0"], "start: (8.000000, 49.000000) is outside the water"),
        (["--spacing", "10", "--margin", "500"], "margin_m: 500 m leaves no water"),
        (["--spacing", "10", "--export", "x.shp"], "--export: unknown export type '.shp'"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(reach: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              extra: list[str], needle: str) -> None:
    outdir = tmp_path / "out"
    outdir.mkdir()
    extra = [str(outdir / e) if e.endswith(".shp") else e for e in extra]
    args = ["plan", str(reach), "--pattern", "tcover", "-o", str(outdir / "p.plan"),
            "--preview", str(outdir / "p.png"), *extra]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert list(outdir.iterdir()) == []


def test_missing_map_and_missing_georeference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(tmp_path / "none.geojson"), "--pattern", "lcover", "--spacing", "5",
                 "-o", str(tmp_path / "a.plan")]) == 2
    assert "none.geojson: file: does not exist" in capsys.readouterr().err
    png = tmp_path / "mask.png"
    Image.fromarray(np.full((20, 50), 255, np.uint8)).save(png)
    assert main(["plan", str(png), "--pattern", "lcover", "--spacing", "5", "-o", str(tmp_path / "a.plan")]) == 2
    assert "mask.png: georeference: image has no georeference" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mask.png"]


def test_grid_map_plans(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "strip.png"
    img = np.zeros((60, 400), np.uint8)
    img[15:45, 5:395] = 255
    Image.fromarray(img).save(png)
    png.with_suffix(".pgw").write_text("2\n0\n0\n-2\n500000\n4100000\n")
    out = tmp_path / "s.plan"
    assert main(["plan", str(png), "--crs", "EPSG:32617", "--pattern", "zcover", "--spacing", "10",
                 "-o", str(out)]) == 0
    plan = read_plan(out)
    assert plan.map["kind"] == "grid" and plan.map["crs"] == "EPSG:32617"
    assert len(plan.items) >= 10


@pytest.mark.timeout(120)
def test_demo_plans_bundled_river(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan-demo", "-o", str(tmp_path / "demo"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    plan = read_plan(tmp_path / "demo" / "roanoke.plan")
    assert plan.map["source"] == "roanoke_river_va.geojson" and "public domain" in plan.map["attribution"]
    assert out["metrics"]["covered_reachable_pct"] >= 97.0
    assert (tmp_path / "demo" / "roanoke.png").stat().st_size > 20_000
