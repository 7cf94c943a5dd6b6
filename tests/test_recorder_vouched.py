"""No sounding is placed on a position the autopilot does not vouch for.

After an autopilot reboot ArduPilot Rover (SITL 4.7) sends GLOBAL_POSITION_INT at
latitude 0, longitude 0 until its EKF has an origin again, then positions while
its EKF is still in constant-position mode (EKF_STATUS_REPORT 0xa7); before this
check the recorder placed soundings between the river and (0, 0) and called them
valid. Here the same sequence is fed to the recorder on a controlled clock: a boat
going north at 2 m/s, a reboot, the zero fixes, the unvouched fixes, a glitch
that jumps 2 km, and the position back.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, read_log

from onboard.recorder import PositionFix, Recorder, RecorderSettings
from onboard.recorder.placement import FixVetter, PlacementSettings

LAT0, LON0 = 49.3654, 8.4968  # the Rhine at Ketsch
M_PER_DEG = 111_320.0


def boat_lat(t_s: float) -> float:
    return LAT0 + 2.0 * t_s / M_PER_DEG


def fix_at(k: int) -> tuple[float, float, bool | None]:
    """(lat, lon, EKF position ok) of fix k (5 Hz): what the autopilot sent."""
    t = k / 5.0
    if 50 <= k < 60:
        return 0.0, 0.0, False  # rebooted: no origin yet
    if 60 <= k < 80:
        return boat_lat(t), LON0, False  # a position, but the EKF does not use GPS yet
    if 100 <= k < 103:
        return boat_lat(t) + 2000 / M_PER_DEG, LON0, None  # a glitch: 2 km in 0.2 s
    return boat_lat(t), LON0, True


def run(tmp_path: Path) -> tuple[dict[str, list[tuple[int, dict]]], Recorder]:  # type: ignore[type-arg]
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("reboot")
    for k in range(150):
        mono = T0_MONO_NS + k * 200_000_000
        clock.advance_to(mono)
        lat, lon, ok = fix_at(k)
        rec.record_fix(PositionFix(mono, clock.time_ns(), lat, lon, 0.0, ekf_position_ok=ok))
        for j in (0, 1):  # 10 Hz soundings
            m2 = mono + j * 100_000_000
            clock.advance_to(m2)
            rec.record_depth(depth_reading(m2, clock.time_ns(), 3.0, 0.2, sentence=f"{2 * k + j}"))
            rec.tick()
    rec.end_run()
    return read_log(rec.files[0]), rec


def test_no_sounding_is_placed_on_a_position_the_autopilot_does_not_vouch_for(tmp_path: Path) -> None:
    log, rec = run(tmp_path)
    fixes = [m for _lt, m in log["/gps/fix"]]
    # Not one (0, 0) fix, glitch or unvouched fix logged as a position.
    assert all(abs(f["latitude"]) > 1 for f in fixes)
    assert all(abs(f["latitude"] - LAT0) * M_PER_DEG < 200 for f in fixes)
    assert len(fixes) == 150 - 10 - 20 - 3
    assert rec.status()["unvouched_fixes"] == 33
    depth = {int(m["sentence"]): m for _lt, m in log["/depth"]}
    assert len(depth) == 300, "every sounding is logged (none lost)"
    valid = [m for m in depth.values() if m["valid"]]
    # Every valid sounding is on the boat's track (within a few metres).
    for m in valid:
        assert abs(m["longitude"] - LON0) < 1e-9
        k = int(m["sentence"])
        assert abs(m["latitude"] - boat_lat(k / 10.0)) * M_PER_DEG < 3.0, m
    # Soundings timed while the position was not vouched for are not valid.
    for k, m in depth.items():
        if 100 <= k < 160 or 200 <= k < 206:
            assert not m["valid"] and "position_not_vouched" in m["flags"], (k, m["flags"])
    assert len(valid) >= 300 - 66 - 4
    texts = [m["detail"] for _lt, m in log["/mission/events"]]
    assert any("position not vouched for by the autopilot" in t and "latitude 0" in t for t in texts)


def test_a_track_that_really_moved_is_taken_after_enough_agreeing_fixes() -> None:
    # A boat towed 2 km on a trailer while the recorder ran: after a jump, fixes that
    # agree with each other become the track again (it cannot refuse forever).
    v = FixVetter(PlacementSettings(jump_confirm_fixes=5))
    assert v.check(0, LAT0, LON0, True) is None
    far = LAT0 + 2000 / M_PER_DEG
    got = [v.check(k * 200_000_000, far + k * 1e-6, LON0, True) for k in range(1, 8)]
    assert all(g is not None and "jump" in g for g in got[:4])
    assert got[4:] == [None, None, None]


@pytest.mark.parametrize("lat,lon,ok,why", [
    (0.0, 0.0, True, "latitude 0"),
    (LAT0, LON0, False, "EKF"),
    (91.0, LON0, None, "out of range"),
])
def test_fixes_the_autopilot_does_not_vouch_for(lat: float, lon: float, ok: bool | None, why: str) -> None:
    reason = FixVetter(PlacementSettings()).check(0, lat, lon, ok)
    assert reason is not None and why in reason
