"""Issue 21's scenario flown end to end: simulator truths -> daemon -> MCAP (real parts).

What the corrections will read is in the log, and the truth to test them against is
beside it: attitude at >= 10 Hz stamped like the fixes, RTK heights with their
accuracies, the water temperature, the boat's geometry in the metadata, two gauges."""

from __future__ import annotations

import csv
import datetime
import json
from pathlib import Path

import numpy as np
import pytest
from hydro_flight import fly_hydro21
from mcap.reader import make_reader

from onboard.sim.bathymetry import body_to_ned


@pytest.mark.timeout(900)
def test_the_acceptance_scenario_is_recorded_with_its_truth(tmp_path: Path) -> None:
    run = fly_hydro21(tmp_path / "h21")
    (path,) = run.mcap
    topics: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _s, ch, msg in reader.iter_messages():
            topics.setdefault(ch.topic, []).append(json.loads(msg.data))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    setup = {k: json.loads(v) for k, v in meta["riverine.survey_setup"].items()}
    assert setup["antenna_to_transducer_m"] == [1.0, 0.4, 0.3]
    assert setup["antenna_height_above_waterline_m"] == pytest.approx(0.1)
    assert setup["transducer_draft_m"] == 0.2 and setup["sounder_sound_speed_mps"] == 1500.0
    # Attitude at >= 10 Hz of the autopilot's clock, heading reversing between lines.
    att = topics["/attitude"]
    boot = np.array([a["time_boot_ms"] for a in att], float)
    span_s = (boot[-1] - boot[0]) / 1000
    assert len(att) / span_s >= 9.5, f"{len(att)} ATTITUDE in {span_s:.0f} s"
    assert np.median(np.diff(boot)) <= 100
    assert max(abs(a["roll_deg"]) for a in att) > 1.5
    hd = np.array([a["heading_deg"] for a in att])
    assert (np.abs(((hd - hd[len(hd) // 3] + 180) % 360) - 180) > 160).any()
    raw = [g for g in topics["/gnss/raw"] if g["fix_type"] == 6]
    assert len(raw) > 100 and raw[-1]["fix_name"] == "rtk_fixed"
    assert raw[-1]["h_acc_m"] == 0.02 and raw[-1]["v_acc_m"] == 0.03
    assert raw[-1]["alt_ellipsoid_m"] - raw[-1]["alt_msl_m"] == pytest.approx(47.6, abs=0.002)
    temps = {t["temperature_c"] for t in topics["/water/temperature"]}
    assert temps == {8.0}
    # The truth: bed elevations on the datum, transducer positions, the rise during the run.
    tt = run.transducer_truth()
    assert len(tt["utc_s"]) > 1000
    assert run.stage_rise_during_mission_m > 0.3
    bed = run.hydro.bed_elevation_lonlat(tt["transducer_lon"], tt["transducer_lat"])
    assert np.nanmax(np.abs(bed - tt["bed_elevation_m"])) < 1e-3
    # Reported ranges are the true ones scaled by 1500 / c(8 °C), within the sounder's noise.
    ratio = np.nanmedian(tt["raw_depth_m"] / tt["true_range_m"])
    assert ratio == pytest.approx(1500.0 / 1439.15, abs=0.003)
    # Transducer = antenna + the lever arm rotated by heading, roll and pitch.
    k = len(run.truth) // 2
    r = next(r for r in run.truth[k:] if r.get("transducer_x_m") is not None)
    n, e, _d = body_to_ned(*np.radians([r["roll_deg"], r["pitch_deg"], r["heading_deg"]]), (1.0, 0.4, 0.3))
    assert (r["transducer_x_m"] - r["x_m"], r["transducer_y_m"] - r["y_m"]) == pytest.approx((e, n), abs=2e-3)
    # Gauges: two, with zones, bracketing the soundings, 0.2 m/km apart.
    levels = {}
    for g in run.gauges:
        lines = g.read_text().splitlines()
        name, lat, lon, chain = (v.strip() for v in lines[0].removeprefix("# gauge:").split(","))
        rows = list(csv.reader(lines[2:]))
        times = [datetime.datetime.fromisoformat(t).timestamp() for t, _ in rows]
        assert times[0] <= tt["utc_s"].min() and times[-1] >= tt["utc_s"].max()
        levels[name] = (float(chain), float(rows[0][1]))
    (c_up, l_up), (c_down, l_down) = levels["upstream"], levels["downstream"]
    assert l_up - l_down == pytest.approx(0.2 * (c_down - c_up) / 1000, abs=0.002)
