"""Georeferencing: soundings placed at the boat's position at the time of the sounding.

A known trajectory (straight runs joined by 180-degree turns of 12 m radius) is
sampled the way the boat samples it: GLOBAL_POSITION_INT at 5 Hz, timed by the
autopilot's boot clock (which drifts 40 ppm against the Pi's) and delivered over
a link with 1-21 ms of jitter and occasional 150-300 ms stalls; soundings at
10 Hz, received a known 120 ms (+-2 ms) after the ping. GPS noise is off, so the
error measured is timing and interpolation only. The positions logged in the
MCAP file are compared with the truth at each sounding's time.
"""

from __future__ import annotations

import json
import math
import random
import statistics
from pathlib import Path

import numpy as np
import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, read_log, tick_until

from missions.river.geo import LocalProjection
from onboard.recorder import (
    MissionEvent,
    PlacementSettings,
    PositionFix,
    Recorder,
    RecorderSettings,
)

LAT0, LON0 = 33.80, -80.85  # the Congaree, where the paper's boat ran
PROJ = LocalProjection(LON0, LAT0)
LATENCY_S = 0.12


def truth_xy(t_s: float, speed_mps: float) -> tuple[float, float]:
    """Racetrack: 120 m straights joined by semicircles of radius 12 m."""
    straight, radius = 120.0, 12.0
    lap = 2 * straight + 2 * math.pi * radius
    s = (t_s * speed_mps) % lap
    if s < straight:
        return s, 0.0
    s -= straight
    if s < math.pi * radius:
        a = s / radius
        return straight + radius * math.sin(a), radius - radius * math.cos(a)
    s -= math.pi * radius
    if s < straight:
        return straight - s, 2 * radius
    a = (s - straight) / radius
    return -radius * math.sin(a), radius + radius * math.cos(a)


def simulate(tmp_path: Path, speed_mps: float, seed: int, duration_s: float = 90.0):
    rng = random.Random(seed)
    clock = FakeClock()
    rec = Recorder(
        RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, placement=PlacementSettings()),
        clock=clock,
    )
    rec.start()
    rec.start_run("sync")
    events: list[tuple[int, str, object]] = []  # (receipt mono, kind, payload)
    boot0_ms = 250_000
    drift = 40e-6
    # Fixes: 5 Hz on the autopilot's clock, delivered late by the link.
    stall_until = -1.0
    for k in range(int(duration_s * 5)):
        t = k / 5.0  # true time, s since T0
        if rng.random() < 0.02:
            stall_until = t + rng.uniform(0.15, 0.3)
        delay = 0.001 + rng.uniform(0, 0.02)
        if t < stall_until:
            delay += stall_until - t  # queued behind a stall, then delivered in a burst
        x, y = truth_xy(t, speed_mps)
        lon, lat = PROJ.to_wgs84(np.array([x]), np.array([y]))
        boot_ms = boot0_ms + round(t * (1 + drift) * 1000)
        events.append((T0_MONO_NS + round((t + delay) * 1e9), "fix", (float(lat[0]), float(lon[0]), boot_ms)))
    truth: dict[int, tuple[float, float]] = {}
    for k in range(int(duration_s * 10)):
        ts = 0.05 + k / 10.0  # the ping
        receipt = ts + LATENCY_S + rng.uniform(-0.002, 0.002)
        truth[k] = truth_xy(ts, speed_mps)
        events.append((T0_MONO_NS + round(receipt * 1e9), "depth", k))
    events.sort(key=lambda e: e[0])
    latest: tuple[float, float] | None = None
    latest_fix_xy: dict[int, tuple[float, float]] = {}
    next_tick = T0_MONO_NS
    for mono, kind, payload in events:
        next_tick = tick_until(rec, clock, next_tick, mono)
        utc = clock.time_ns()
        if kind == "fix":
            lat, lon, boot_ms = payload  # type: ignore[misc]
            rec.record_fix(PositionFix(mono, utc, lat, lon, 0.0, time_boot_ms=boot_ms))
            latest = (lat, lon)
        else:
            k = payload  # type: ignore[assignment]
            rec.record_depth(depth_reading(
                mono, utc, raw=3.0, offset=0.2, source="DPT", talker="SD",
                sentence=f"$SDDPT,3.0,0.2*00 k={k}", latency_s=LATENCY_S,
            ))
            if latest is not None:
                x, y = PROJ.to_local(np.array([latest[1]]), np.array([latest[0]]))
                latest_fix_xy[k] = (float(x[0]), float(y[0]))
    rec.end_run()
    (path,) = rec.files
    placed: dict[int, tuple[float, float]] = {}
    flags: dict[int, list[str]] = {}
    for _lt, m in read_log(path)["/depth"]:
        k = int(m["sentence"].rsplit("k=", 1)[1])
        flags[k] = m["flags"]
        if m["latitude"] is not None:
            x, y = PROJ.to_local(np.array([m["longitude"]]), np.array([m["latitude"]]))
            placed[k] = (float(x[0]), float(y[0]))
    err = [math.dist(placed[k], truth[k]) for k in placed]
    err_latest = [math.dist(latest_fix_xy[k], truth[k]) for k in latest_fix_xy]
    return err, err_latest, flags, len(truth)


def p99(xs: list[float]) -> float:
    return float(np.percentile(xs, 99))


@pytest.mark.parametrize("speed_mps", [2.0, 5.0])
def test_soundings_are_placed_within_centimetres_of_the_truth(tmp_path: Path, speed_mps: float) -> None:
    err, err_latest, flags, n = simulate(tmp_path, speed_mps, seed=int(speed_mps * 10))
    assert len(err) == n, "every sounding is logged with a position"
    med, top = statistics.median(err), p99(err)
    med_l, top_l = statistics.median(err_latest), p99(err_latest)
    print(f"{speed_mps} m/s: interpolated median {med * 1000:.1f} mm p99 {top * 1000:.1f} mm; "
          f"latest fix median {med_l:.3f} m p99 {top_l:.3f} m")
    # The acceptance: median <= 0.1 m, p99 <= 0.5 m ...
    assert med <= 0.1 and top <= 0.5
    # ... and what the bracketing interpolation actually achieves: centimetre level
    # (DESIGN.md measured 3-8 mm median, 2-4 cm p99 on the real autopilot).
    assert med <= 0.01 * speed_mps / 2 + 0.005
    assert top <= 0.05 * speed_mps / 2 + 0.01
    # "Latest fix" tagging is an order of magnitude worse.
    assert med_l >= 0.04 * speed_mps
    assert med_l >= 10 * med
    assert sum("extrapolated" in f for f in flags.values()) <= 0.01 * n


def _gap_run(tmp_path: Path, settings: RecorderSettings) -> dict[str, dict[str, object]]:
    clock = FakeClock()
    rec = Recorder(settings, clock=clock)
    rec.start()
    rec.start_run("gap")
    fixes = [0.0, 0.2, 0.4, 1.6, 1.8, 2.0]  # a 1.2 s gap in the fixes
    sound = [round(0.1 * k, 1) for k in range(1, 19)]
    ev = [(t, "f") for t in fixes] + [(t, "d") for t in sound]
    for t, kind in sorted(ev, key=lambda e: (e[0], e[1] == "d")):
        mono = T0_MONO_NS + round(t * 1e9) + (1 if kind == "d" else 0)
        clock.advance_to(mono)
        if kind == "f":
            rec.record_fix(PositionFix(mono, clock.time_ns(), LAT0 + t * 1e-5, LON0, 0.0,
                                       time_boot_ms=1_000_000 + round(t * 1000)))
        else:
            rec.record_depth(depth_reading(mono, clock.time_ns(), 4.0, 0.0, "DBT", sentence=f"t={t}"))
        rec.tick()
    rec.end_run()
    depth = {m["sentence"]: m for _lt, m in read_log(rec.files[0])["/depth"]}
    assert len(depth) == len(sound), "no sounding is dropped"
    outside = [m for s, m in depth.items() if float(s[2:]) < 0.4 or float(s[2:]) > 1.6]
    assert all(m["flags"] == [] and m["valid"] for m in outside)
    return {s: m for s, m in depth.items() if 0.4 < float(s[2:]) < 1.6}


def test_wide_bracket_is_flagged_not_dropped(tmp_path: Path) -> None:
    # Waiting long enough for the fix after the gap: every sounding is interpolated.
    settings = RecorderSettings(
        logs_dir=tmp_path, min_free_bytes=0, flush_interval_s=3.0,
        placement=PlacementSettings(max_wait_s=1.5, wide_bracket_s=0.5),
    )
    in_gap = _gap_run(tmp_path, settings)
    assert in_gap and all(m["flags"] == ["wide_bracket"] for m in in_gap.values())
    assert all(m["valid"] and abs(m["bracket_s"] - 1.2) < 1e-6 for m in in_gap.values())
    assert in_gap["t=1.0"]["latitude"] == pytest.approx(LAT0 + 1.0 * 1e-5, abs=1e-9)


def test_with_the_default_wait_a_long_gap_is_extrapolated_then_flagged(tmp_path: Path) -> None:
    in_gap = _gap_run(tmp_path, RecorderSettings(logs_dir=tmp_path, min_free_bytes=0))
    kinds = {s: m["flags"] for s, m in in_gap.items()}
    # 0.5 s waits: soundings up to 1.0 s gave up on the fix at 1.6 s and extrapolated.
    assert all(kinds[f"t={t / 10:.1f}"] == ["extrapolated"] for t in range(5, 11))
    assert all(kinds[f"t={t / 10:.1f}"] == ["wide_bracket"] for t in range(11, 16))


def test_a_sounding_waits_for_its_later_fix_but_not_forever(tmp_path: Path) -> None:
    clock = FakeClock()
    settings = RecorderSettings(
        logs_dir=tmp_path, min_free_bytes=0, placement=PlacementSettings(max_wait_s=0.4)
    )
    rec = Recorder(settings, clock=clock)
    rec.start()
    rec.start_run("wait")
    for k in range(3):  # fixes at 0, 0.2, 0.4 s; then the link goes quiet
        mono = T0_MONO_NS + k * 200_000_000
        clock.advance_to(mono)
        rec.record_fix(PositionFix(mono, clock.time_ns(), LAT0 + k * 1e-5, LON0, 0.0))
    mono = T0_MONO_NS + 500_000_000
    clock.advance_to(mono)
    rec.record_depth(depth_reading(mono, clock.time_ns(), 2.0, 0.1, "DPT", sentence="late"))
    assert rec.placer.pending == 1, "waits for the fix after it"
    clock.advance_to(mono + 300_000_000)
    rec.tick()
    assert rec.placer.pending == 1
    clock.advance_to(mono + 450_000_000)
    rec.tick()
    assert rec.placer.pending == 0, "placed once max_wait_s has passed"
    rec.end_run()
    (m,) = [m for _lt, m in read_log(rec.files[0])["/depth"]]
    assert m["flags"] == ["extrapolated"] and m["valid"]
    assert m["latitude"] == pytest.approx(LAT0 + 2.5e-5, abs=1e-9)


def test_soundings_while_the_link_is_lost_are_flagged_stale_and_invalid(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("link")
    for k in range(40):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k == 10:
            rec.record_event(MissionEvent(mono, clock.time_ns(), "link_lost"))
        if k == 20:
            rec.record_event(MissionEvent(mono, clock.time_ns(), "link_regained"))
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), LAT0 + k * 1e-6, LON0, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0, 0.2, sentence=str(k)))
        rec.tick()
    rec.end_run()
    depth = {int(m["sentence"]): m for _lt, m in read_log(rec.files[0])["/depth"]}
    assert len(depth) == 40
    for k, m in depth.items():
        lost = 10 <= k < 20
        assert ("stale_link" in m["flags"]) == lost, k
        assert m["valid"] == (not lost), k


def test_soundings_from_the_simulator_land_on_its_truth(tmp_path: Path) -> None:
    """The issue's set-up, end to end: the simulator flies a survey at 2 m/s with
    GPS noise off, GLOBAL_POSITION_INT at 5 Hz, soundings at 10 Hz with a known
    latency; the recorder places each sounding and the simulator's ground truth
    (its true position at the ping) scores it. The Pi-side receipt times are the
    simulator's clock plus a seeded 1-21 ms link jitter for the fixes."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from support.inproc import InProcessSim
    from support.missiongen import river_survey

    from onboard.sim.runner import SimConfig

    latency_s = 0.08
    sim = InProcessSim(SimConfig(
        map_path=str(Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"),
        listen=[], depth_link=str(tmp_path / "depth"), sidescan_link=str(tmp_path / "sidescan"),
        truth=str(tmp_path / "truth.jsonl"), gps_noise_m=0.0, depth_rate_hz=10.0,
        depth_latency_s=latency_s, depth_baud=38400,  # 10 Hz of DPT+DBT does not fit in 4800 baud
    ))
    try:
        gcs = sim.gcs()
        sim.run_until(11.0)  # the EKF uses GPS from 10 s: AUTO is refused before
        sim.vehicle.params.set("WP_SPEED", 2.0)
        send = gcs.send_to_vehicle
        send(mav.MAVLink_command_long_message(1, 1, 511, 0, 33, 200_000, 0, 0, 0, 0, 0))  # 5 Hz
        gcs.upload_mission(river_survey(sim.sim.river, 6, per_line=3, spacing_m=15.0))
        gcs.start_mission()
        sim.run_until(sim.clock.t + 45.0)
        fixes = [m for m in gcs.received("GLOBAL_POSITION_INT") if m.lat != 0]
        speed = max(m.groundspeed for m in gcs.received("VFR_HUD"))
    finally:
        sim.close()
    records = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
    assert 1.8 < speed < 2.3, f"the boat ran at {speed:.2f} m/s, not 2"
    # Score from 2 s after the stream was set to 5 Hz (before it, the 1 Hz boot
    # default leaves soundings waiting longer than max_wait_s for their later fix).
    t0_ms = fixes[-1].time_boot_ms - 45_000 + 2_000
    fast = [m for m in fixes if m.time_boot_ms >= t0_ms]
    rate_hz = (len(fast) - 1) / ((fast[-1].time_boot_ms - fast[0].time_boot_ms) / 1000)
    assert 4.5 < rate_hz < 5.5, f"fixes at {rate_hz:.1f} Hz"

    rng = random.Random(3)
    base_ns = T0_MONO_NS + 100 * 10**9  # the Pi's monotonic time at the autopilot's boot
    events: list[tuple[int, str, object]] = []
    for m in fixes:
        delay_ns = round((0.001 + rng.uniform(0, 0.02)) * 1e9)
        events.append((base_ns + m.time_boot_ms * 10**6 + delay_ns, "fix", m))
    truth: dict[int, tuple[float, float]] = {}
    for r in records:
        if not r["sent"] or not fast[0].time_boot_ms < r["t_boot_ms"] < fast[-1].time_boot_ms:
            continue
        truth[r["seq"]] = (r["lon"], r["lat"])
        sent_ms = r["t_boot_ms"] + (r["t_sim_sent_s"] - r["t_sim_s"]) * 1000
        events.append((base_ns + round(sent_ms * 1e6), "depth", r))
    assert len(truth) > 300
    events.sort(key=lambda e: e[0])
    # "Sounder latency known": ping to the sentence's last byte, as a crew calibrates
    # it (the simulator's latency plus the bytes' time on the wire, ~6 ms at 38400).
    known_latency_s = statistics.median(
        r["t_sim_sent_s"] - r["t_sim_s"] for r in records if r["seq"] in truth
    )
    assert latency_s < known_latency_s < latency_s + 0.02

    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path / "logs", min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("sim")
    next_tick = events[0][0]
    for mono, kind, payload in events:
        next_tick = tick_until(rec, clock, next_tick, mono)
        if kind == "fix":
            m = payload
            rec.record_fix(PositionFix(mono, clock.time_ns(), m.lat / 1e7, m.lon / 1e7,  # type: ignore[attr-defined]
                                       0.0, time_boot_ms=m.time_boot_ms))  # type: ignore[attr-defined]
        else:
            r = payload
            rec.record_depth(depth_reading(
                mono, clock.time_ns(), raw=r["raw_depth_m"], offset=r["offset_m"],  # type: ignore[index]
                sentence=f"seq={r['seq']}", latency_s=known_latency_s,  # type: ignore[index]
            ))
    rec.end_run()
    (path,) = rec.files
    proj = LocalProjection(*next(iter(truth.values())))
    err = []
    for _lt, m in read_log(path)["/depth"]:
        seq = int(m["sentence"].removeprefix("seq="))
        if seq not in truth:
            continue
        assert m["latitude"] is not None, f"sounding {seq} has no position: {m}"
        got = proj.to_local(np.array([m["longitude"]]), np.array([m["latitude"]]))
        want = proj.to_local(np.array([truth[seq][0]]), np.array([truth[seq][1]]))
        err.append(math.hypot(float(got[0][0] - want[0][0]), float(got[1][0] - want[1][0])))
    assert len(err) == len(truth), "every sounding is logged"
    med, top = statistics.median(err), p99(err)
    print(f"simulator, 2 m/s, 5 Hz fixes, 10 Hz soundings: median {med * 1000:.1f} mm, p99 {top * 1000:.1f} mm")
    # The acceptance: median <= 0.1 m, p99 <= 0.5 m; measured 3.8 / 13 mm
    # ("latest fix" tagging would be ~0.2-0.4 m at this speed and rate).
    assert med <= 0.1 and top <= 0.5
    assert med <= 0.02 and top <= 0.1
