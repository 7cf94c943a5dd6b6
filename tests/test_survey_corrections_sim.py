"""Issue 21 end to end on the simulator: h21rec's `riverine sim --scenario hydro21` flown by the
real daemon (tests/hydro_flight.py), processed by `missions.survey`, scored against the
simulator's truth.

Soundings are paired with the truth's records by UTC (one constant offset fitted: the
log stamps a sounding at its receipt less the configured latency) and by the raw range
the sounder sent; at 20x the log's times carry ~0.1 simulated s of wall-clock jitter,
so the horizontal ≤ 0.05 m check is not made here (see the report: 5x run).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from missions.survey.corrections import CorrectionSwitches
from missions.survey.logs import read_logs
from missions.survey.plans import parse_plan
from missions.survey.process import DatumOptions, process
from missions.survey.s44 import ORDERS
from missions.survey.sensors import read_sensors
from missions.survey.tpu import TpuParams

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
