"""Issue 21 end to end on the simulator: h21rec's `riverine sim --scenario hydro21` flown by the
real daemon (tests/hydro_flight.py), processed by `missions.survey`, scored against the
simulator's truth. One flight serves the whole file (it is ~80 s of the suite): what the
log records of the scenario and its truth, then the corrections scored against it.

Soundings are paired with the truth's records by UTC (one constant offset fitted: the
log stamps a sounding at its receipt less the configured latency) and by the raw range
the sounder sent; at 20x the log's times carry ~0.1 simulated s of wall-clock jitter,
so the horizontal ≤ 0.05 m check is not made here (see the report: 5x run).
"""

from __future__ import annotations

import csv
import datetime
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from missions.survey.corrections import CorrectionSwitches
from missions.survey.logs import read_logs
from missions.survey.plans import parse_plan
from missions.survey.process import DatumOptions, process
from missions.survey.s44 import ORDERS
from missions.survey.sensors import read_sensors
from missions.survey.tpu import TpuParams
from onboard.sim.bathymetry import body_to_ned

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

#: The simulator's sounder: 0.02 m + 0.5 % of depth (docs/simulator.md, hydro21).
SIM_TPU = TpuParams(sounder_a_m=0.02, sounder_b=0.005)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Any:
    from hydro_flight import fly_hydro21

    run = fly_hydro21(tmp_path_factory.mktemp("h21sim"), speedup=20.0)
    recs = sorted((r for r in run.truth if r.get("sent") and r.get("raw_depth_m") is not None),
                  key=lambda r: r["utc_s"])
    return run, recs


def _pair(t_s: np.ndarray, raw: np.ndarray, recs: list[dict[str, Any]]) -> np.ndarray:
    tu = np.asarray([r["utc_s"] for r in recs])
    traw = np.asarray([r["raw_depth_m"] for r in recs])
    best: tuple[float, np.ndarray] | None = None
    for shift in np.arange(-0.6, 0.61, 0.05):
        out = np.full(len(t_s), -1)
        dts = []
        lo = np.searchsorted(tu, t_s + shift - 0.5)
        hi = np.searchsorted(tu, t_s + shift + 0.5)
        for i in range(len(t_s)):
            cand = np.arange(lo[i], hi[i])
            cand = cand[np.abs(traw[cand] - raw[i]) < 0.006]
            if len(cand):
                k = cand[np.argmin(np.abs(tu[cand] - t_s[i] - shift))]
                out[i] = k
                dts.append(abs(tu[k] - t_s[i] - shift))
        score = float(np.median(dts)) if dts else 9.0
        if best is None or score < best[0]:
            best = (score, out)
    assert best is not None
    return best[1]


def _score(flown: Any, mode: str, sw: CorrectionSwitches) -> dict[str, float]:
    run, recs = flown
    log = read_logs(run.mcap)
    sen = read_sensors(run.mcap)
    plan = parse_plan(log.plans[0], "plan") if log.plans else None
    sep = float(run.settings.geoid_separation_m)
    pr = process(log, sen, plan, DatumOptions(vertical=mode, gauges=tuple(map(str, run.gauges)),  # type: ignore[arg-type]
                                              separation_m=sep, tpu=SIM_TPU, switches=sw))
    ok = log.sounding_ok
    idx = _pair(log.sounding_t_ns[ok] / 1e9, sen.raw_depth_m[ok], recs)
    good = pr.accepted & (idx >= 0)
    assert good.mean() > 0.6, good.mean()  # measured 0.68-0.83 at 20x (pairing, GNSS gaps rejected)
    bed = np.asarray([recs[int(k)]["bed_elevation_m"] if k >= 0 else np.nan for k in idx])
    err = (pr.corrected.bed_elevation_m - bed)[good]
    depth = pr.corrected.depth_below_surface_m[good]
    return {
        "special": float(np.mean(np.abs(err) <= ORDERS[1].tvu_max(depth))),
        "within_tvu": float(np.mean(np.abs(err) <= pr.tpu.tvu95_m[good])),
        "bias": float(np.median(err)),
    }


@pytest.mark.parametrize("mode", ["water_level", "gnss"])
def test_simulator_bed_elevations_meet_special_order(flown: Any, mode: str) -> None:
    r = _score(flown, mode, CorrectionSwitches())
    assert r["special"] >= 0.95, r
    assert abs(r["bias"]) < 0.05, r
    assert 0.90 <= r["within_tvu"] <= 0.99, r


@pytest.mark.parametrize("off", ["sound_speed", "draft", "vertical"])
def test_simulator_each_vertical_correction_matters(flown: Any, off: str) -> None:
    r = _score(flown, "water_level", CorrectionSwitches(**{off: False}))
    assert r["special"] < 0.95 or r["within_tvu"] < 0.9, (off, r)


def test_truth_file_is_the_simulators(flown: Any) -> None:
    run, recs = flown
    assert len(recs) > 1000 and Path(run.truth_path).exists()
    assert json.loads(Path(run.truth_path).read_text().splitlines()[0])["seq"] == 1


def test_the_acceptance_scenario_is_recorded_with_its_truth(flown: Any) -> None:
    """What the corrections read is in the log, and the truth is beside it: attitude at
    >= 10 Hz stamped like the fixes, RTK heights with their accuracies, the water
    temperature, the boat's geometry in the metadata, two gauges."""
    run, _recs = flown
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
