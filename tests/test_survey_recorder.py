"""The survey tool on a log written by the real recorder (onboard/recorder), not the fixture.

The boat flies the plan kinematically; fixes (5 Hz, on the autopilot's clock)
and soundings (10 Hz, received 120 ms after the ping) go through
``onboard.recorder.Recorder`` exactly as the daemon feeds it, with line 1 flown
with the sounder silent. The survey tool must read that file by the contract
alone and find the same things as on the fixture's logs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
import survey_flight as sf
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, tick_until

from missions.survey.coverage import assess_coverage
from missions.survey.depthmap import build_depth_map
from missions.survey.fill import plan_fill
from missions.survey.logs import read_logs
from missions.survey.plans import read_plan
from onboard.recorder import PlacementSettings, PositionFix, Recorder, RecorderSettings

SILENT = 1
LATENCY_S = 0.12


@pytest.mark.timeout(120)
def test_recorder_log_gives_the_map_the_gap_and_the_fill(tmp_path: Path) -> None:
    reach = sf.sim_reach(tmp_path, seed=2, length_m=300.0)
    plan = sf.lines_plan(reach)
    plan_path = tmp_path / "reach.plan"
    plan_path.write_text(json.dumps(plan.doc))
    flight = sf.fly(reach, plan, position_noise_m=0.0, seed=4)
    clock = FakeClock()
    rec = Recorder(
        RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, placement=PlacementSettings()), clock=clock
    )
    rec.start()
    rec.start_run("survey", plan=plan_path.read_bytes())
    flon, flat = reach.proj.to_wgs84(flight.fix_x, flight.fix_y)
    events: list[tuple[int, int, object]] = []
    for t, la, lo in zip(flight.fix_t_ns - sf.T0_NS, flat, flon, strict=True):
        events.append((T0_MONO_NS + int(t) + 5_000_000, 0, (float(la), float(lo), 250_000 + int(t) // 10**6)))
    for t, d, ln in zip(flight.t_ns - sf.T0_NS, flight.depth_m, flight.line, strict=True):
        if ln == SILENT:
            continue
        events.append((T0_MONO_NS + int(t) + int(LATENCY_S * 1e9), 1, float(d)))
    events.sort(key=lambda e: e[0])
    next_tick = T0_MONO_NS
    for mono, kind, payload in events:
        next_tick = tick_until(rec, clock, next_tick, mono)
        utc = clock.time_ns()
        if kind == 0:
            lat, lon, boot_ms = payload  # type: ignore[misc]
            rec.record_fix(PositionFix(mono, utc, lat, lon, 0.0, time_boot_ms=boot_ms))
        else:
            depth = payload
            assert isinstance(depth, float)
            rec.record_depth(depth_reading(
                mono, utc, raw=round(depth - 0.2, 2), offset=0.2, sentence="$SDDPT", latency_s=LATENCY_S,
            ))
    rec.end_run()
    (path,) = rec.files

    log = read_logs([path])
    assert log.plans, "the recorder attaches the plan"
    assert log.n_valid > 0.9 * int((flight.line != SILENT).sum())
    splan = read_plan(plan_path)
    rep = assess_coverage(log, splan)
    status = {ln.id: ln.status for ln in rep.lines}
    assert status.pop(SILENT) == "sonar_off"
    assert set(status.values()) == {"sounded"}
    sx, sy = rep.frame.to_xy(*splan.start_lonlat)
    route = plan_fill(rep, splan, start_xy=(float(sx), float(sy)))
    assert [s.source_line for s in route.stretches] == [SILENT]

    dm = build_depth_map(log, None)  # the plan attached to the log is not needed for the grid
    gx, gy = dm.grid.spec.centres()
    lon, lat = dm.frame.to_lonlat(gx, gy)
    truth = reach.truth(*reach.proj.to_local(lon, lat))
    near_track = shapely.contains_xy(rep.achieved_xy, gx, gy) & np.isfinite(dm.grid.depth_m) & np.isfinite(truth)
    err = dm.grid.depth_m[near_track] - truth[near_track]
    assert float(np.sqrt(np.mean(err**2))) < 0.15
