"""`riverine demo`: the README's main command, end to end, with --json."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from executor_plans import make_plan_doc
from recorder_helpers import mcap_doctor
from shapely.geometry import Point, shape

from onboard.cli.demo import DEMO_MAP
from onboard.cli.main import build_parser
from onboard.recorder.catalog import describe

pytest.importorskip("onboard.sim.harness")


def _have_planner() -> bool:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return "plan" in getattr(sub, "choices", {})


def _passes_in_the_reach(path: Path) -> Path:
    props = json.loads(DEMO_MAP.read_text())["features"][0]
    (la, pa), (lb, pb) = props["properties"]["start_lonlat"], props["properties"]["end_lonlat"]
    doc = make_plan_doc(length_m=200, width_m=40, spacing_m=20, margin_m=5, vertex_step_m=50,
                        lon0=(la + lb) / 2, lat0=(pa + pb) / 2, origin_xy=(-100, -20))
    water = shape(props["geometry"])
    assert all(water.contains(Point(it["params"][5], it["params"][4]))
               for it in doc["mission"]["items"])
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.timeout(420)
def test_demo_flies_records_and_summarises(tmp_path: Path) -> None:
    args = [sys.executable, "-m", "onboard.cli", "demo", "--json", "--out", str(tmp_path / "d"),
            "--spacing", "40"]  # wider passes: same code, a shorter survey; the README's speed-up (40x)
    if not _have_planner():
        # The planner's `riverine plan` is not in this build: fly a given plan instead.
        args += ["--plan", str(_passes_in_the_reach(tmp_path / "passes.plan"))]
    out = subprocess.run(args, capture_output=True, text=True, timeout=400, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    s = json.loads(out.stdout)
    assert s["daemon_exit"] == 0
    # Its wall time (under 2 minutes idle) is a figure, not an assertion: see
    # benchmarks/ and the closing note; a busy machine must not fail the demo.
    assert s["soundings"] > 200 and s["valid_soundings"] > 0.9 * s["soundings"]
    assert s["fixes"] > 200
    # "N s here" is this computer's time (receipt clock), not the GPS's sped-up time.
    assert s["duration_s"] <= s["wall_s"] < s["simulated_duration_s"], s
    # The boat flew the plan: distance close to the plan's length (plus the transit).
    assert 0.8 * s["planned_length_m"] < s["distance_m"] < 1.6 * s["planned_length_m"] + 400
    assert s["coverage_pct"] > (70 if _have_planner() else 10)
    assert s["depth_min_m"] is not None and 0 < s["depth_min_m"] < s["depth_max_m"] < 30
    assert "OpenStreetMap" in s["attribution"]
    assert s["mcap"] and all(describe(Path(f)).complete for f in s["mcap"])
    for f in s["mcap"]:  # the format's own doctor: in log_time order, indexes sorted, ...
        summary, findings = mcap_doctor(Path(f))
        # Not even the advisory SMALL_CHUNKS: the finished file is rewritten in large
        # chunks (compact.py), though a chunk closed at every flush while recording.
        assert summary["messages"] > 0 and findings == [], f"{f}: {findings[:5]}"
    png = Path(s["picture"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
