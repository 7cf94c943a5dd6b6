"""The simulator's hydrographic truths (issue 21): lever arm, water level, sound speed,
attitude, GNSS heights and gauges, checked against hand-worked values."""

from __future__ import annotations

import csv
import datetime
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support.inproc import InProcessSim

from missions.survey.soundspeed import fresh_water_sound_speed
from onboard.sim.bathymetry import SCENARIOS, Bathymetry, Hydro, HydroSettings, body_to_ned
from onboard.sim.errors import SimConfigError
from onboard.sim.runner import SimConfig

MAP = str(Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson")
HYDRO21 = HydroSettings(**SCENARIOS["hydro21"])


def test_the_lever_arm_turns_with_the_boat() -> None:
    arm = (1.0, 0.4, 0.3)
    n, e, d = body_to_ned(0.0, 0.0, 0.0, arm)
    assert (n, e, d) == pytest.approx((1.0, 0.4, 0.3))
    n, e, d = body_to_ned(0.0, 0.0, math.pi, arm)  # the line flown the other way
    assert (n, e, d) == pytest.approx((-1.0, -0.4, 0.3))
    n, e, d = body_to_ned(0.0, 0.0, math.pi / 2, arm)  # heading east: forward is east
    assert (n, e, d) == pytest.approx((-0.4, 1.0, 0.3))
    # Bow up 10°: the transducer, 1 m ahead, rises by sin(10°); starboard down 10°: 0.4 m
    # to starboard sinks by 0.4 sin(10°).
    _, _, d = body_to_ned(0.0, math.radians(10), 0.0, (1.0, 0.0, 0.0))
    assert d == pytest.approx(-math.sin(math.radians(10)))
    _, _, d = body_to_ned(math.radians(10), 0.0, 0.0, (0.0, 0.4, 0.0))
    assert d == pytest.approx(0.4 * math.sin(math.radians(10)))


def test_bed_elevation_water_level_and_sound_speed_are_what_the_settings_say() -> None:
    bathy = Bathymetry.from_map(MAP, 0)
    h = Hydro(bathy, HYDRO21)
    x, y = bathy.river.nearest_water_start()
    s = float(h.chainage(x, y))
    depth = float(bathy.depth(x, y))
    assert float(h.bed_elevation(x, y)) == pytest.approx(100.0 - 0.2 * s / 1000 - depth)
    # Rising 0.4 m linearly over 1200 s: the depth below the surface grows with it, the bed stays.
    assert float(h.water_level(x, y, 600.0)) == pytest.approx(100.0 - 0.2 * s / 1000 + 0.2)
    assert float(h.water_level(x, y, 5000.0)) - float(h.water_level(x, y, 0.0)) == pytest.approx(0.4)
    assert float(h.depth(x, y, 1200.0)) == pytest.approx(depth + 0.4)
    # Downstream the level is lower by the slope.
    gauges = h.gauges()
    up, down = gauges
    assert down["chainage_m"] > up["chainage_m"] + 1000
    drop = float(h.level_at_chainage(up["chainage_m"], 0)) - float(h.level_at_chainage(down["chainage_m"], 0))
    assert drop == pytest.approx(0.2 * (down["chainage_m"] - up["chainage_m"]) / 1000)
    # 8 °C water, a sounder set to 1500 m/s: it reads 4.2 % deep.
    assert HYDRO21.true_sound_speed_mps == pytest.approx(float(fresh_water_sound_speed(8.0)))
    assert HYDRO21.range_factor == pytest.approx(1500.0 / 1439.15, rel=1e-4)
    assert HYDRO21.antenna_height_m == pytest.approx(0.1)
    # The chainage is smooth up to the banks (no dry-cell zeros mixed in).
    f = bathy.river.field
    ii, jj = np.nonzero(f.wet & (f.dist_bank_m < 1.5 * f.cell_m))
    xs, ys = f.x0 + jj * f.cell_m, f.y0 + ii * f.cell_m
    assert np.all(np.abs(h.chainage(xs, ys) - f.along_m[ii, jj]) < 1e-6)


def test_bad_settings_are_refused_by_name() -> None:
    with pytest.raises(SimConfigError, match="lever arm"):
        HydroSettings(lever_arm_m=(50.0, 0.4, 0.3))
    with pytest.raises(SimConfigError, match="antenna would be under water"):
        HydroSettings(lever_arm_m=(1.0, 0.4, 0.1), draft_m=0.2)
    with pytest.raises(SimConfigError, match="sounder sound speed 900"):
        HydroSettings(sounder_sound_speed_mps=900.0)


def _sim(tmp: Path, hydro: HydroSettings | None, **kw: Any) -> InProcessSim:
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = SimConfig(map_path=MAP, listen=[], depth_link=str(tmp / "depth"), sidescan_link=str(tmp / "sidescan"),
                    truth=str(tmp / "truth.jsonl"), hydro=hydro, gauges_dir=str(tmp / "gauges"),
                    gauge_interval_s=10.0, **kw)
    return InProcessSim(cfg)


def _fly_out_and_back(sim: InProcessSim) -> Any:
    gcs = sim.gcs()
    sim.run_until(15.0)  # boot, fix, EKF
    x0, y0 = sim.sim.boat.state.x, sim.sim.boat.state.y
    f = sim.sim.river.field
    fx = f.sample_scalar(f.flow_x, x0, y0)
    fy = f.sample_scalar(f.flow_y, x0, y0)
    norm = math.hypot(fx, fy)
    ux, uy = fx / norm, fy / norm
    wps = [sim.sim.to_lonlat(x0 + ux * d, y0 + uy * d) for d in (120.0, 10.0)]
    gcs.upload_mission([(lat, lon) for lon, lat in wps])
    gcs.start_mission()
    sim.run_until(120.0)
    return gcs


def test_the_sounder_measures_at_the_transducer_with_its_own_sound_speed(tmp_path: Path) -> None:
    sim = _sim(tmp_path, HYDRO21, depth_noise_m=0.0, gps_noise_m=0.02)
    sim.sim.sounder.noise_frac = 0.0  # exact ranges (the rounding of the truth record only)
    try:
        gcs = _fly_out_and_back(sim)
        hydro = sim.sim.hydro
        assert hydro is not None
        recs = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
        moving = [r for r in recs if r["raw_depth_m"] is not None and r["t_sim_s"] > 20]
        assert len(moving) > 300
        headings = np.array([r["heading_deg"] for r in moving])
        assert (np.abs(((headings - headings[0] + 180) % 360) - 180) > 150).any(), "the boat turned back"
        for r in moving[::10]:
            hd, roll, pitch = math.radians(r["heading_deg"]), math.radians(r["roll_deg"]), math.radians(r["pitch_deg"])
            n, e, d = body_to_ned(roll, pitch, hd, (1.0, 0.4, 0.3))
            assert r["transducer_x_m"] == pytest.approx(r["x_m"] + e, abs=2e-3)
            assert r["transducer_y_m"] == pytest.approx(r["y_m"] + n, abs=2e-3)
            below = d - 0.1
            assert r["transducer_below_waterline_m"] == pytest.approx(below, abs=1e-4)
            # Depth below the surface at the transducer, from the bed and the level at t.
            assert r["depth_m"] == pytest.approx(r["water_level_m"] - r["bed_elevation_m"], abs=1e-3)
            assert r["bed_elevation_m"] == pytest.approx(
                float(hydro.bed_elevation(r["transducer_x_m"], r["transducer_y_m"])), abs=1e-3)
            # No noise: the sounder reports the true range times 1500 / c(8 °C).
            true_range = r["depth_m"] - below
            assert r["raw_depth_m"] == pytest.approx(true_range * 1500.0 / 1439.1467, abs=2e-4)
        rolls = np.array([r["roll_deg"] for r in moving])
        assert 1.5 < rolls.max() <= 2.0 and -2.0 <= rolls.min() < -1.5
        # ATTITUDE carries the same roll and pitch; GPS_RAW_INT the antenna's heights.
        att = gcs.received("ATTITUDE")
        assert max(abs(m.roll) for m in att) > math.radians(1.5)
        raw = [m for m in gcs.received("GPS_RAW_INT") if m.fix_type == 6]
        assert len(raw) > 10
        last = raw[-1]
        assert (last.h_acc, last.v_acc) == (20, 30)
        assert last.alt_ellipsoid - last.alt == 47600
        s = sim.sim.boat.state
        expect = hydro.antenna_ellipsoid_height(sim.clock.t, s.x, s.y)
        assert abs(last.alt_ellipsoid / 1000 - expect) < 0.15, "RTK-like: centimetres"
        st = sim.sim.state()["hydro"]
        assert st["stage_rise_m"] == pytest.approx(0.4 * 120 / 1200, abs=1e-3)
        assert st["water_level_m"] - st["bed_elevation_m"] > 0.3
        dpt = (tmp_path / "truth.jsonl").read_text()
        assert '"temperature_c":8.0' in dpt
    finally:
        sim.close()
    # Two gauges, 10 s apart, with a zone; closing adds a row past the end.
    files = sorted((tmp_path / "gauges").glob("gauge_*.csv"))
    assert [f.name for f in files] == ["gauge_downstream.csv", "gauge_upstream.csv"]
    up = files[1].read_text().splitlines()
    assert up[0].startswith("# gauge: upstream, ") and len(up[0].split(",")) == 4
    assert up[1] == "time,level_m"
    rows = list(csv.reader(up[2:]))
    times = [datetime.datetime.fromisoformat(t) for t, _ in rows]
    assert all(t.tzinfo is not None for t in times)
    assert [round((b - a).total_seconds(), 3) for a, b in zip(times, times[1:], strict=False)] == [10.0] * (len(rows) - 1)
    assert len(rows) >= 13  # 0..120 s and one after
    levels = [float(v) for _, v in rows]
    chain = float(up[0].split(",")[3])
    assert levels[0] == pytest.approx(100.0 - 0.2 * chain / 1000, abs=6e-4)
    assert levels[12] - levels[0] == pytest.approx(0.4 * 120 / 1200, abs=1e-3)


def test_without_the_truths_the_simulator_is_as_it_was(tmp_path: Path) -> None:
    """Same seed, no hydro settings vs. the neutral ones: the same soundings."""
    plain = _sim(tmp_path / "a", None)
    neutral = _sim(tmp_path / "b", HydroSettings())
    try:
        for s in (plain, neutral):
            s.run_until(30.0)
    finally:
        plain.close()
        neutral.close()
    a = [json.loads(x) for x in (tmp_path / "a" / "truth.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (tmp_path / "b" / "truth.jsonl").read_text().splitlines()]
    assert len(a) == len(b) > 100
    assert [r["sentence"] for r in a] == [r["sentence"] for r in b]
    assert "transducer_x_m" not in a[0] and not (tmp_path / "a" / "gauges").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--lever-arm", "50,0.4,0.3"], "lever arm (50.0, 0.4, 0.3)"),
    (["--lever-arm", "1,0.4"], "--lever-arm '1,0.4': expected three numbers"),
    (["--scenario", "hydro21", "--water-temp", "nan"], "--water-temp nan"),
    (["--gauges", "/tmp"], "--gauges: needs the hydrographic truths"),
    (["--scenario", "hydro21", "--sounder-sound-speed", "900"], "sounder sound speed 900"),
])
def test_riverine_sim_refuses_bad_truths_naming_the_option(args: list[str], message: str,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from onboard.cli.main import main

    assert main(["sim", "--map", MAP, *args]) == 2
    assert message in capsys.readouterr().err


def test_the_named_scenario_is_what_the_issue_asks_for() -> None:
    import argparse

    from onboard.sim.cli import _gps_noise, hydro_settings, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["sim", "--map", MAP, "--scenario", "hydro21"])
    st = hydro_settings(args)
    assert st.lever_arm == (1.0, 0.4, 0.3) and st.water_temperature_c == 8.0
    assert st.sounder_sound_speed_mps == 1500.0 and st.stage_rise_m == 0.4 and st.slope_m_per_km == 0.2
    assert st.gnss_heights and st.gnss_fix_type == 6 and _gps_noise(args) == 0.02
    one = hydro_settings(parser.parse_args(["sim", "--map", MAP, "--scenario", "hydro21", "--slope", "0"]))
    assert one.slope_m_per_km == 0.0 and one.stage_rise_m == 0.4
    assert hydro_settings(parser.parse_args(["sim", "--map", MAP])) is None
