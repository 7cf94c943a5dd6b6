"""`riverine demo`: the README's main command, end to end, with --json: the flight, the
log, and the corrected product (issue 21) scored against the simulator's truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from executor_plans import make_plan_doc
from recorder_helpers import mcap_doctor
from shapely.geometry import Point, shape

from onboard.cli.demo import DEMO_MAP
from onboard.cli.main import build_parser
from onboard.recorder.catalog import describe

pytest.importorskip("onboard.sim.launcher")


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
    _assert_corrected_product(s["product"])


def _assert_corrected_product(p: dict[str, Any]) -> None:
    """Bed elevations on the gauges' datum with TPU, crosslines, S-44, GeoTIFF, BAG, report."""
    import h5py
    import numpy as np
    import tifffile

    lineage = " | ".join(p["lineage"])
    for applied in ("lever arm: antenna to transducer [1.0, 0.4, 0.3]", "Marczak", "1500.0 m/s",
                    "draft: 0.200 m", "gauge 'upstream'", "gauge 'downstream'"):
        assert applied in lineage, (applied, lineage)
    assert p["vertical_datum"] == "gauge datum (simulated)"
    # The simulator's levels: 100.0 m at the upstream end, rising 0.4 m during the run.
    # Rejected soundings are listed by reason. The QC filter's spikes stay under 2 %. Soundings
    # the log lacks an input for (no attitude within 1 s, ...) are rejected, never corrected
    # wrongly: 22-23 of 6,567 idle or beside 5 CPU burners, but 468 in a CI run at load 10
    # and 698 of 6,340 at load 20. The cause: at 40x a 1 s attitude gap is 25 ms of wall
    # time, and the simulator skips stream messages while more than 8 KiB wait unread
    # (STREAM_BACKLOG, as ArduPilot sends a stream only when its port has room), which a
    # descheduled daemon leaves there. At 1x on the boat that is 1 s of a stalled reader.
    n, by = p["soundings"], p["rejected_by_reason"]
    assert n > 200 and sum(by.values()) == p["rejected"] < 0.20 * n, by
    assert by.get("spike", 0) < 0.02 * n, by
    assert 85.0 < p["elevation_min_m"] < p["elevation_max_m"] < 100.5
    # Crosslines: the check lines' differences within the Special TVU at >= 95 % of crossings.
    cx = p["crosslines"]
    assert cx["crossings"] >= 3, cx  # 40 m passes: 4 measured (15 at the README's 25 m)
    assert cx["within_pct"] >= 95.0 and abs(cx["mean_m"]) < 0.1, cx
    # Against the simulator's bed: the nodes the product claims meet Special TVU at >= 95 %,
    # and their own TVU95 holds the error. No upper bound here: the simulator draws no
    # draft, lever-arm or gauge error, which the TPU carries, so near the lines it is
    # cautious on the simulator (measured 95.9 % at 25 m passes, 99.3 % at 40 m).
    tr = p["truth"]
    assert tr["nodes"] > 500 and tr["nodes"] == p["nodes"], tr
    assert tr["within_special_pct"] >= 95.0, tr
    assert tr["within_tvu95_pct"] >= 90.0, tr
    assert abs(tr["bias_m"]) < 0.05 and tr["abs_error_median_m"] < 0.1, tr
    s44 = p["s44"]
    assert s44["pct_meeting"]["Special"] >= 50.0, s44
    assert s44["single_beam_survey_order"] in ("1b", "2", "none")
    assert "cannot claim feature detection" in p["single_beam_statement"]
    # The files: GeoTIFF (elevation, TVU95) equal to the BAG's bands; the report.
    with tifffile.TiffFile(p["geotiff"]) as tf:
        bands = tf.asarray()
    elev, tvu = (bands[..., 0], bands[..., 1]) if bands.shape[-1] == 2 else (bands[0], bands[1])
    assert int(np.isfinite(elev).sum()) == p["nodes"]
    with h5py.File(p["bag"]) as bag:
        be = bag["BAG_root/elevation"][()][::-1]
        bu = bag["BAG_root/uncertainty"][()][::-1]
    fin = np.isfinite(elev)
    assert np.allclose(be[fin], elev[fin], atol=1e-4) and np.allclose(bu[fin], tvu[fin], atol=1e-4)
    assert np.all(be[~fin] == 1e6)
    html = Path(p["report"]).read_text()
    assert "IHO S-44" in html and "Crosslines" in html and "data:image/png;base64," in html
    pic = Path(p["picture"]).read_bytes()
    assert pic[:8] == b"\x89PNG\r\n\x1a\n" and len(pic) > 20_000
