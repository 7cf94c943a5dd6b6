"""Corrections per sounding (missions/survey/corrections.py, gauges.py, separation.py): hand-worked cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from missions.survey import corrections as cor
from missions.survey.errors import SurveyInputError
from missions.survey.gauges import level_at, read_gauge
from missions.survey.separation import gtx_bytes, read_gtx
from missions.survey.soundspeed import fresh_water_sound_speed

A = np.asarray


def test_lever_arm_rotates_with_heading_roll_and_pitch() -> None:
    # Level, heading north: forward is north, starboard is east.
    n, e, d = cor.rotate_body_to_ned((1.0, 0.4, 0.3), A([0.0]), A([0.0]), A([0.0]))
    assert (n[0], e[0], d[0]) == pytest.approx((1.0, 0.4, 0.3))
    # Heading east (90°): forward is east, starboard is south.
    n, e, d = cor.rotate_body_to_ned((1.0, 0.4, 0.3), A([0.0]), A([0.0]), A([90.0]))
    assert (n[0], e[0], d[0]) == pytest.approx((-0.4, 1.0, 0.3))
    # Heading reversed (180°): the offset flips, as between survey lines.
    n, e, _ = cor.rotate_body_to_ned((1.0, 0.4, 0.3), A([0.0]), A([0.0]), A([180.0]))
    assert (n[0], e[0]) == pytest.approx((-1.0, -0.4))
    # Roll 10° starboard down: a point 1 m to starboard drops by sin 10°.
    _, e, d = cor.rotate_body_to_ned((0.0, 1.0, 0.0), A([10.0]), A([0.0]), A([0.0]))
    assert (e[0], d[0]) == pytest.approx((np.cos(np.radians(10)), np.sin(np.radians(10))))
    # Pitch 5° bow up: a point 1 m forward rises by sin 5°; a point 1 m down moves forward.
    n, _, d = cor.rotate_body_to_ned((1.0, 0.0, 0.0), A([0.0]), A([5.0]), A([0.0]))
    assert (n[0], d[0]) == pytest.approx((np.cos(np.radians(5)), -np.sin(np.radians(5))))
    n, _, d = cor.rotate_body_to_ned((0.0, 0.0, 1.0), A([0.0]), A([5.0]), A([0.0]))
    assert (n[0], d[0]) == pytest.approx((np.sin(np.radians(5)), np.cos(np.radians(5))))


def test_transducer_turned_onto_grid_north_by_the_convergence() -> None:
    # 1 m true north where grid north is 2° east of true north: -sin 2° easting on the grid.
    x, y = cor.transducer_xy(A([100.0]), A([200.0]), A([1.0]), A([0.0]), A([2.0]))
    assert (x[0], y[0]) == pytest.approx((100.0 - np.sin(np.radians(2)), 200.0 + np.cos(np.radians(2))))
    conv = cor.meridian_convergence_deg(32617, A([-79.0]), A([37.3]))  # east of the zone's -81° meridian
    assert 1.1 < conv[0] < 1.3


def test_heading_interpolates_through_north() -> None:
    t = A([0, 1_000_000_000], np.int64)
    r, p, h, ok = cor.attitude_at(t, A([0.0, 2.0]), A([0.0, 0.0]), A([359.0, 1.0]), A([500_000_000], np.int64))
    assert h[0] == pytest.approx(0.0, abs=1e-9) or h[0] == pytest.approx(360.0)
    assert r[0] == pytest.approx(1.0) and ok[0]
    _, _, _, ok = cor.attitude_at(t, A([0.0, 2.0]), A([0.0, 0.0]), A([0.0, 0.0]), A([2_000_000_000], np.int64))
    assert not ok[0]  # outside the record


def test_sound_speed_settlement_and_both_vertical_references() -> None:
    c8 = fresh_water_sound_speed(8.0)
    assert c8 == pytest.approx(1439.2, abs=0.3)
    assert cor.true_range(A([10.0]), 1500.0, A([1440.0]))[0] == pytest.approx(9.6)
    assert cor.settlement(A([0.0, 1.0, 1.5, 5.0]), ((0.0, 0.0), (2.0, 0.04)))[2] == pytest.approx(0.03)
    setup = cor.SurveySetup((1.0, 0.4, 0.3), 0.1, 0.2, 1500.0)
    one = A([0.0])
    common = dict(t_ns=A([0], np.int64), x_antenna=A([500.0]), y_antenna=A([1000.0]), raw_range_m=A([3.0]),
                  speed_mps=one, roll_deg=one, pitch_deg=one, heading_deg=one, convergence_deg=one,
                  sound_speed_mps=A([1440.0]), setup=setup)
    wl = cor.apply_corrections(cor.CorrectionInputs(**common, vertical="water_level", water_level_m=A([100.0])))
    # 3.0 m * 1440/1500 = 2.88 m below a transducer 0.2 m deep: bed 100 - 3.08.
    assert wl.range_m[0] == pytest.approx(2.88)
    assert wl.bed_elevation_m[0] == pytest.approx(96.92)
    assert wl.depth_below_datum_m[0] == pytest.approx(-96.92)
    assert (wl.x[0], wl.y[0]) == pytest.approx((500.4, 1001.0))  # heading north: forward + starboard
    gn = cor.apply_corrections(cor.CorrectionInputs(**common, vertical="gnss", antenna_ellipsoid_h_m=A([130.1]),
                                                    separation_m=A([30.0])))
    # antenna 100.1 m on the datum, transducer 0.3 m below it, bed 2.88 m below that.
    assert gn.bed_elevation_m[0] == pytest.approx(96.92)
    assert gn.water_surface_m[0] == pytest.approx(100.0)
    off = cor.apply_corrections(cor.CorrectionInputs(**common, vertical="water_level", water_level_m=A([100.0])),
                                cor.CorrectionSwitches(sound_speed=False, lever_arm=False))
    assert off.bed_elevation_m[0] == pytest.approx(96.8) and off.x[0] == 500.0


def test_a_lever_arm_of_50_m_is_refused_naming_key_and_value() -> None:
    with pytest.raises(SurveyInputError, match=r"antenna_to_transducer_m \[50.0, 0.4, 0.3\].*forward offset 50.0 m"):
        cor.SurveySetup((50.0, 0.4, 0.3), source="run.mcap").check()


def _gauge(tmp: Path, rows: list[str], name: str = "g.csv", header: str = "# gauge: up, 33.8, -80.95") -> Path:
    p = tmp / name
    p.write_text("\n".join([header, "time,level_m", *rows]) + "\n")
    return p


def test_gauge_files_bad_input_named_by_file_line_and_value(tmp_path: Path) -> None:
    with pytest.raises(SurveyInputError, match=r"g.csv:4: time '2026-06-01T10:05:00' has no zone"):
        read_gauge(_gauge(tmp_path, ["2026-06-01T10:00:00+02:00,1.0", "2026-06-01T10:05:00,1.1"]))
    with pytest.raises(SurveyInputError, match=r"g.csv:4: time 2026-06-01T09:55:00\+02:00 is before line 3"):
        read_gauge(_gauge(tmp_path, ["2026-06-01T10:00:00+02:00,1.0", "2026-06-01T09:55:00+02:00,1.1"]))
    with pytest.raises(SurveyInputError, match=r"g.csv:4: time 2026-06-01T08:00:00Z repeats line 3"):
        read_gauge(_gauge(tmp_path, ["2026-06-01T10:00:00+02:00,1.0", "2026-06-01T08:00:00Z,1.1"]))
    with pytest.raises(SurveyInputError, match=r"g.csv:3: level_m 'abc' is not a number"):
        read_gauge(_gauge(tmp_path, ["2026-06-01T10:00:00+02:00,abc"]))
    with pytest.raises(SurveyInputError, match="no '# gauge"):
        read_gauge(_gauge(tmp_path, ["2026-06-01T10:00:00+02:00,1.0"], header=""))
    g, warns = read_gauge(_gauge(tmp_path, [
        "2026-06-01T10:00:00+02:00,1.00", "2026-06-01T10:15:00+02:00,1.02",
        "2026-06-01T13:15:00+02:00,1.05", "2026-06-01T13:30:00+02:00,1.60"]))
    assert any("g.csv:5: gap of 180 min" in w for w in warns)
    assert any("g.csv:6: level jumps +0.550 m" in w for w in warns)
    with pytest.raises(SurveyInputError, match="fall outside it"):
        g.level_at(A([g.t_ns[-1] + 10**9], np.int64))


def test_level_between_two_gauges_honours_the_slope(tmp_path: Path) -> None:
    rows_up = ["2026-06-01T10:00:00Z,101.0", "2026-06-01T11:00:00Z,101.4"]
    rows_dn = ["2026-06-01T10:00:00Z,100.8", "2026-06-01T11:00:00Z,101.2"]
    up, _ = read_gauge(_gauge(tmp_path, rows_up, "up.csv"))
    dn, _ = read_gauge(_gauge(tmp_path, rows_dn, "dn.csv", "# gauge: dn, 33.8, -80.94"))
    t = A([up.t_ns[0] + 1800 * 10**9] * 3, np.int64)  # half-way in time: +0.2 m
    lv, warns = level_at([up, dn], A([0.0, 1000.0]), t, A([0.0, 250.0, 1000.0]))
    assert lv == pytest.approx([101.2, 101.15, 101.0])  # 0.2 m/km falling downstream
    assert not warns
    lv, warns = level_at([up, dn], A([0.0, 1000.0]), t[:1], A([1500.0]))
    assert lv[0] == pytest.approx(100.9) and "extrapolated" in warns[0]


def test_separation_grid_gtx_and_a_reach_it_does_not_cover(tmp_path: Path) -> None:
    v = np.array([[30.0, 31.0], [32.0, 33.0]])  # south row first
    p = tmp_path / "sep.gtx"
    p.write_bytes(gtx_bytes(33.0, -81.0, 1.0, 1.0, v))
    g = read_gtx(p)
    assert g.at(A([-80.5]), A([33.5]))[0] == pytest.approx(31.5)
    assert g.at(A([-81.0]), A([34.0]))[0] == pytest.approx(32.0)
    with pytest.raises(SurveyInputError, match=r"sep.gtx: separation grid covers .* 1 sounding\(s\) lie outside it"):
        g.at(A([-79.5]), A([33.5]))


def test_a_50_m_lever_arm_in_the_log_is_refused_naming_the_log() -> None:
    from missions.survey.sensors import setup_from_metadata

    meta = {"antenna_to_transducer_m": "[1.0, 50.0, 0.3]", "transducer_draft_m": "0.2"}
    with pytest.raises(SurveyInputError, match=r"run.mcap: riverine.survey_setup: antenna_to_transducer_m .* "
                                               r"starboard offset 50.0 m is over 10 m"):
        setup_from_metadata(meta, "run.mcap")
    with pytest.raises(SurveyInputError, match=r"transducer_draft_m: '0,2' is not JSON"):
        setup_from_metadata({"transducer_draft_m": "0,2"}, "run.mcap")


def test_speed_over_ground_through_bursty_receipt_times() -> None:
    # 2 m/s, 5 soundings a second; their receipt times in bursts (5 ms apart, then the
    # next second), as a sped-up simulator or a buffered serial read delivers them.
    k = np.arange(200)
    t_true = k * 0.2
    t_rx = (k // 5) + (k % 5) * 0.005
    x = 2.0 * t_true
    v = cor.speed_over_ground((t_rx * 1e9).astype(np.int64), x, np.zeros_like(x))
    # within 17.5 % (times up to 0.8 s off in a 6 s window): for the latency and settlement terms
    assert np.all(np.abs(v[20:-20] - 2.0) < 0.35), v[20:-20]
    # Evenly timed: exact; a single sounding: 0.
    v = cor.speed_over_ground((t_true * 1e9).astype(np.int64), x, np.zeros_like(x))
    assert np.allclose(v, 2.0)
    assert cor.speed_over_ground(np.array([0], np.int64), np.array([0.0]), np.array([0.0])).tolist() == [0.0]
