"""Corrections and TPU end to end on a synthetic truth (tests/survey_truth.py).

The issue's scenario — lever arm (1.0, 0.4, 0.3) m with the heading reversing between
lines, 8 °C water with the sounder at 1500 m/s, the stage rising 0.4 m, 0.2 m/km
between two gauges — on the simulator's bed, written as a recorder log. This is
our own truth, not yet the simulator's (h21rec's): same checks, next step there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import survey_truth as st

from missions.survey.corrections import CorrectionSwitches
from missions.survey.errors import SurveyInputError
from missions.survey.logs import read_logs
from missions.survey.plans import parse_plan
from missions.survey.process import DatumOptions, process
from missions.survey.s44 import ORDERS
from missions.survey.sensors import read_sensors

SPECIAL = ORDERS[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[st.Truth, Path, list[Path]]:
    return st.make_run(tmp_path_factory.mktemp("truth"))


def _check(run: tuple[st.Truth, Path, list[Path]], mode: str, sw: CorrectionSwitches) -> dict[str, float]:
    truth, mc, gauges = run
    log = read_logs([mc])
    pr = process(log, read_sensors([mc]), parse_plan(log.plans[0], "plan"),
                 DatumOptions(vertical=mode, gauges=tuple(map(str, gauges)), separation_m=st.SEPARATION,  # type: ignore[arg-type]
                              switches=sw))
    tr = np.load(mc.parent / "truth.npz")
    ok = log.sounding_ok
    acc = pr.accepted
    err = (pr.corrected.bed_elevation_m - tr["bed"][ok])[acc]
    xt, yt = pr.frame.to_xy(tr["lon_t"][ok], tr["lat_t"][ok])
    herr = np.hypot(pr.corrected.x - xt, pr.corrected.y - yt)[acc]
    return {
        "special": float(np.mean(np.abs(err) <= SPECIAL.tvu_max(pr.corrected.depth_below_surface_m[acc]))),
        "within_tvu": float(np.mean(np.abs(err) <= pr.tpu.tvu95_m[acc])),
        "h_median": float(np.median(herr)),
        "within_thu": float(np.mean(herr <= pr.tpu.thu95_m[acc])),
        "bias": float(np.median(err)),
    }


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["water_level", "gnss"])
def test_corrected_soundings_meet_special_order_and_land_at_the_transducer(
    run: tuple[st.Truth, Path, list[Path]], mode: str
) -> None:
    r = _check(run, mode, CorrectionSwitches())
    assert r["special"] >= 0.95, r
    assert r["h_median"] <= 0.05, r
    assert abs(r["bias"]) < 0.06, r


@pytest.mark.slow
def test_tpu_is_calibrated_on_soundings(run: tuple[st.Truth, Path, list[Path]]) -> None:
    # GNSS heights: every error source of the truth is a random draw per sounding, so the
    # share within TVU95 estimates the calibration (water level carries one draft error
    # per run: one draw, measured 0.92 for this seed, not a calibration test).
    r = _check(run, "gnss", CorrectionSwitches())
    assert 0.93 <= r["within_tvu"] <= 0.97, r
    assert r["within_thu"] >= 0.93, r


@pytest.mark.slow
@pytest.mark.parametrize(("mode", "off"), [
    ("water_level", "lever_arm"), ("water_level", "sound_speed"), ("water_level", "draft"),
    ("water_level", "vertical"), ("gnss", "vertical"), ("gnss", "sound_speed"),
])
def test_each_correction_matters(run: tuple[st.Truth, Path, list[Path]], mode: str, off: str) -> None:
    r = _check(run, mode, CorrectionSwitches(**{off: False}))
    # Off, the product fails what it passes on: Special Order against the truth, the
    # transducer's place, or its own TPU (sound speed: 4 % of 1-5 m is within Special
    # at these depths, but biased beyond what the TPU allows).
    failed = r["special"] < 0.95 or r["h_median"] > 0.05 or r["within_tvu"] < 0.93
    assert failed, (off, r)


def test_no_temperature_in_the_log_is_an_error_naming_the_file(tmp_path: Path) -> None:
    _, mc, gauges = st.make_run(tmp_path, with_temperature=False)
    log = read_logs([mc])
    with pytest.raises(SurveyInputError, match=r"run.mcap: no water temperature .* --sound-speed"):
        process(log, read_sensors([mc]), None, DatumOptions(vertical="water_level", gauges=tuple(map(str, gauges))))
    # A measured speed is the way out.
    pr = process(log, read_sensors([mc]), None,
                 DatumOptions(vertical="water_level", gauges=tuple(map(str, gauges)), sound_speed_mps=1439.0))
    assert "measured 1439.0 m/s" in pr.lineage[1]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["water_level", "gnss"])
def test_nodes_meet_special_order_and_their_tvu_holds(run: tuple[st.Truth, Path, list[Path]], mode: str) -> None:
    from missions.survey.process import grid_product

    truth, mc, gauges = run
    log = read_logs([mc])
    plan = parse_plan(log.plans[0], "plan")
    pr = process(log, read_sensors([mc]), plan,
                 DatumOptions(vertical=mode, gauges=tuple(map(str, gauges)), separation_m=st.SEPARATION))  # type: ignore[arg-type]
    prod = grid_product(pr, plan, max_distance_m=5.0)  # the CLI's default: half the 10 m line spacing
    gx, gy = prod.spec.centres()  # type: ignore[attr-defined]
    lon, lat = pr.frame.to_lonlat(gx, gy)
    err = prod.elevation_m - truth.bed_lonlat(lon, lat)
    ok = np.isfinite(err)
    # The product holds the nodes a sounding supports (within one 2 m node spacing); the
    # kriged surface beyond them is interpolation, kept for the picture (docs/survey.md).
    assert prod.interpolated_m is not None and prod.interpolated_tvu95_m is not None
    assert prod.support_m == 2.0
    assert 3000 < ok.sum() < np.isfinite(prod.interpolated_m).sum()
    special = np.mean(np.abs(err[ok]) <= SPECIAL.tvu_max(prod.depth_m[ok]))
    within = np.mean(np.abs(err[ok]) <= prod.tvu95_m[ok])
    assert special >= 0.95, special  # measured 0.9997 / 1.0
    # Near the lines the node TVU is dominated by the systematic terms (draft, lever arm,
    # separation), drawn once per run here: above 95 % in one run (measured 0.983 / 0.992).
    assert within >= 0.93, within
    # The kriged surface out to half the line spacing, as this test checked before the
    # product kept only supported nodes: same checks, same bounds.
    err = prod.interpolated_m - truth.bed_lonlat(lon, lat)
    ok = np.isfinite(err)
    assert ok.sum() > 5000
    assert prod.interpolated_depth_m is not None
    special = np.mean(np.abs(err[ok]) <= SPECIAL.tvu_max(prod.interpolated_depth_m[ok]))
    within = np.mean(np.abs(err[ok]) <= prod.interpolated_tvu95_m[ok])
    assert special >= 0.95, special
    # Measured 0.970-0.983 (seeds 1 and 3): a little cautious against the 93-97 %
    # (the kriging sigma next to the lines is conservative); beyond 0.985 it is not a TPU.
    assert 0.93 <= within <= 0.985, within
