"""Issue 28, classes 4-6: numbers from files, bounded work, coordinates and maps.

Every case runs the ``riverine`` dispatcher in-process and checks exit 2, a message
naming the file (or option), the field and the value, and no traceback.
"""

from __future__ import annotations

import copy
import json
import resource
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from onboard.cli.main import build_parser, main

RIVERS = Path(__file__).parent / "data" / "rivers"
RHINE = RIVERS / "rhine_ketsch_mannheim_de.geojson"
ROANOKE = RIVERS / "roanoke_river_va.geojson"


@pytest.fixture(scope="module")
def plan_doc(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("plan")
    assert main(["plan", str(RHINE), "--pattern", "lcover", "--spacing", "40", "-o", str(d / "p.plan")]) == 0
    doc: dict[str, Any] = json.loads((d / "p.plan").read_text())
    return doc


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.err


@pytest.mark.parametrize(("key", "value"), [("footprint_m", -5), ("footprint_m", float("nan")),
                                            ("spacing_m", float("nan")), ("margin_m", float("inf")),
                                            ("footprint_m", 1e300), ("spacing_m", "10")])
def test_a_plans_numbers_are_checked_like_the_command_lines(
        plan_doc: dict[str, Any], tmp_path: Path, key: str, value: object,
        capsys: pytest.CaptureFixture[str]) -> None:
    doc = copy.deepcopy(plan_doc)
    doc["riverine"]["parameters"][key] = value
    bad = tmp_path / "bad.plan"
    bad.write_text(json.dumps(doc))
    rc, err = _run(["metrics", str(bad)], capsys)
    assert rc == 2, err
    assert f"{bad}: riverine.parameters.{key}:" in err and "metres" in err, err


def _far_fence(plan_doc: dict[str, Any]) -> dict[str, Any]:
    doc = copy.deepcopy(plan_doc)
    for poly in doc["geoFence"]["polygons"]:
        poly["polygon"] = [[lat + 0.5, lon] for lat, lon in poly["polygon"]]  # ~55 km north
    return doc


def test_a_fence_far_from_the_items_is_a_warning_in_metrics(
        plan_doc: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "fence.plan"
    bad.write_text(json.dumps(_far_fence(plan_doc)))
    rc, err = _run(["metrics", str(bad)], capsys)
    assert rc == 0
    assert f"{bad}: item 1 is 5" in err and "outside the plan's geofence" in err, err


def test_mission_load_refuses_a_plan_outside_its_fence_before_sending(
        plan_doc: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "fence.plan"
    bad.write_text(json.dumps(_far_fence(plan_doc)))
    sock_path = tmp_path / "c.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as srv:  # a daemon's socket that counts callers
        srv.bind(str(sock_path))
        srv.listen(1)
        srv.setblocking(False)
        rc, err = _run(["mission", "load", str(bad), "--socket", str(sock_path)], capsys)
        assert rc == 2, err
        assert f"{bad}: mission.items[0]:" in err and "outside the geofence" in err, err
        with pytest.raises(BlockingIOError):
            srv.accept()  # nobody connected: nothing was sent


def test_z_cover_at_a_nanometre_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _run(["plan", str(RHINE), "--pattern", "zcover", "--spacing", "1e-9", "-o", str(tmp_path / "z.plan")],
                   capsys)
    assert rc == 2 and "spacing_m: 1e-09: below 0.1 m" in err, err
    assert not (tmp_path / "z.plan").exists()


def _limited(argv: list[str]) -> subprocess.CompletedProcess[str]:
    def limit() -> None:  # 1.5 GB of address space, as the target
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**29, 3 * 2**29))

    return subprocess.run([sys.executable, "-m", "onboard.cli", *argv], capture_output=True, text=True,
                          timeout=170, check=False, preexec_fn=limit)


@pytest.mark.timeout(180)
@pytest.mark.parametrize(("pattern", "spacing"), [("lcover", "0.5"), ("lcover", "0.01"), ("tcover", "1"),
                                                  ("lcover", "1e-9")])
def test_a_spacing_too_fine_is_refused_with_the_estimate_before_planning(
        tmp_path: Path, pattern: str, spacing: str) -> None:
    out = _limited(["plan", str(ROANOKE), "--pattern", pattern, "--spacing", spacing, "-o", str(tmp_path / "x.plan")])
    assert out.returncode == 2, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "MemoryError" not in out.stderr
    if float(spacing) >= 0.1:
        assert "candidate waypoints" in out.stderr and "at most 400,000" in out.stderr, out.stderr
        assert "km of survey" in out.stderr and "fits this map" in out.stderr


def test_the_budget_estimate_refuses_before_any_cross_section_is_built(monkeypatch: pytest.MonkeyPatch) -> None:
    from missions.errors import BadInputError
    from missions.planner import pipeline
    from missions.planner.base import PlanParams
    from missions.river.maps import load_map

    def no_frame(*_a: object, **_k: object) -> None:
        raise AssertionError("the frame was built")

    monkeypatch.setattr(pipeline.ReachFrame, "build", no_frame)
    river = load_map(ROANOKE)
    with pytest.raises(BadInputError, match=r"spacing_m: 0\.3 m asks for about"):
        pipeline.plan_path(river, "lcover", PlanParams(spacing_m=0.3))
    with pytest.raises(BadInputError, match=r"delta_w_m: 0\.2 m asks for"):
        pipeline.plan_path(river, "lcover", PlanParams(spacing_m=10.0, delta_w_m=0.2))


def test_json_nested_10000_deep_is_bad_input_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    deep = tmp_path / "deep.plan"
    deep.write_text("[" * 10_000 + "]" * 10_000)
    for argv in (["metrics", str(deep)], ["mission", "load", str(deep), "--socket", str(tmp_path / "no.sock")]):
        rc, err = _run(argv, capsys)
        assert rc == 2 and f"{deep}: file: JSON nested 10,000 deep" in err, err
    gj = tmp_path / "deep.geojson"
    gj.write_text('{"type": ' + "[" * 10_000 + "]" * 10_000 + "}")
    rc, err = _run(["plan", str(gj), "--pattern", "lcover", "--spacing", "10", "-o", str(tmp_path / "x.plan")],
                   capsys)
    assert rc == 2 and f"{gj}: file: JSON nested 10,001 deep" in err, err


def test_an_oversized_plan_file_is_refused_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from missions.plans.planfile import MAX_PLAN_CHARS

    big = tmp_path / "big.plan"
    with big.open("wb") as f:
        f.truncate(MAX_PLAN_CHARS + 1)
    rc, err = _run(["mission", "load", str(big), "--socket", str(tmp_path / "no.sock")], capsys)
    assert rc == 2 and f"{big}:" in err and "at most" in err, err
    big.write_text(" " * (MAX_PLAN_CHARS + 1))
    rc, err = _run(["metrics", str(big)], capsys)
    assert rc == 2 and f"{big}: file:" in err and "at most" in err, err


@pytest.mark.parametrize("argv", [
    ["plan", "m.geojson", "--pattern", "lcover", "--spacing", "10", "-o", "x.plan", "--start", "-80.0,37.2",
     "--end", "-79.843314,-37.228552"],
    ["survey", "fill", "a.mcap", "--plan", "p.plan", "-o", "g.plan", "--start", "-80.0,37.2"],
    ["sim", "--map", "m.geojson", "--home", "-80.0,37.2"],
])
def test_negative_coordinates_parse_as_typed(argv: list[str]) -> None:
    args = build_parser().parse_args(argv)
    got = args.home if argv[0] == "sim" else args.start
    assert got in ((-80.0, 37.2), "-80.0,37.2"), got
    if argv[0] == "plan":
        assert args.end == (-79.843314, -37.228552)


def test_the_roanoke_reach_plans_from_a_start_typed_plainly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The README's example: a start west of Greenwich without "=".
    rc = main(["plan", str(ROANOKE), "--pattern", "zcover", "--spacing", "20", "-o", str(tmp_path / "r.plan"),
               "--start", "-80.086859,37.283044", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    doc = json.loads((tmp_path / "r.plan").read_text())
    assert doc["riverine"]["parameters"]["start_lonlat"] == pytest.approx([-80.086859, 37.283044], abs=1e-4)


@pytest.mark.parametrize("value", ["--", "-", "nan", "inf", "-5", "1e999", "ten"])
def test_bad_spacings_exit_2_without_a_traceback(
        value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["plan", str(RHINE), "--pattern", "lcover", f"--spacing={value}", "-o", str(tmp_path / "x.plan")]
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own refusal
        rc = int(e.code or 0)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "spacing" in err, err


def _map_file(tmp_path: Path, geometry: dict[str, Any]) -> Path:
    p = tmp_path / "m.geojson"
    p.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": geometry}))
    return p


def _box(lon0: float, lon1: float, lat0: float = -17.0, lat1: float = -16.998) -> list[list[float]]:
    return [[lon0, lat0], [lon1, lat0], [lon1, lat1], [lon0, lat1], [lon0, lat0]]


@pytest.mark.parametrize(("name", "geometry", "says"), [
    ("antimeridian", {"type": "MultiPolygon", "coordinates": [[_box(179.98, 180.0)], [_box(-180.0, -179.98)]]},
     "geometry: crosses the antimeridian"),
    ("bow tie", {"type": "Polygon", "coordinates": [[[8.0, 49.0], [8.01, 49.001], [8.01, 49.0], [8.0, 49.001],
                                                      [8.0, 49.0]]]},
     "geometry: self-intersecting: its outline crosses itself at lon, lat 8.005 49.0005"),
    ("NaN vertex", {"type": "Polygon", "coordinates": [[[8.0, 49.0], [8.01, 49.0], ["NaN", 49.001],
                                                         [8.0, 49.001], [8.0, 49.0]]]},
     "geometry.coordinates: malformed: vertex 2 of a ring is (nan, 49.001)"),
])
def test_odd_maps_are_named_for_what_they_are(
        tmp_path: Path, name: str, geometry: dict[str, Any], says: str, capsys: pytest.CaptureFixture[str]) -> None:
    m = _map_file(tmp_path, geometry)
    text = m.read_text().replace('"NaN"', "NaN")  # JSON as Python and many tools write it
    m.write_text(text)
    rc, err = _run(["plan", str(m), "--pattern", "lcover", "--spacing", "10", "-o", str(tmp_path / "x.plan")],
                   capsys)
    assert rc == 2, (name, err)
    assert f"{m}: {says}" in err, err
    assert "disconnected" not in err
