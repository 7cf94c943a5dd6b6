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


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(120)
async def test_through_an_autopilot_reboot_every_valid_sounding_is_on_the_river(tmp_path: Path) -> None:
    # The daemon's path from the vehicle link to the recorder (fix_input with the
    # link's EKF verdict), on both backends, through a forced reboot mid-mission. The
    # sounder is a stand-in here (readings fed at 10 Hz): the SITL has none; where
    # each sounding is placed is the recorder's doing, which is what is tested.
    import asyncio
    import time

    from executor_backend import vehicle
    from executor_config import executor_config
    from shapely.geometry import Point

    from missions.river.geo import LocalProjection
    from onboard.daemon.recording import fix_input
    from onboard.executor import MissionExecutor

    async with vehicle(tmp_path) as v, v.link() as link:
        rec = Recorder(RecorderSettings(logs_dir=tmp_path / "logs", min_free_bytes=0))
        rec.start()
        rec.start_run("reboot")

        async def positions() -> None:
            async for p in link.position.stream():
                rec.record_fix(fix_input(p, link.position_vouched()))

        async def soundings() -> None:
            while True:
                rec.record_depth(depth_reading(time.monotonic_ns(), time.time_ns(), 3.0, 0.2))
                rec.tick()
                await asyncio.sleep(0.1)

        tasks = [asyncio.create_task(positions(), name="positions"),
                 asyncio.create_task(soundings(), name="soundings")]
        try:
            (tmp_path / "data").mkdir()
            plan = tmp_path / "reach.plan"
            import json
            plan.write_text(json.dumps(v.plan_doc()))
            cfg = executor_config(tmp_path / "data", min_battery_pct=20)
            async with MissionExecutor(link, cfg) as ex:
                await ex.load(plan)
                await ex.start()
                await link.item_reached.next(lambda r: r.seq >= 2, v.wall(120) + 10, "item 2 reached")
                reboots = link.reboots
                v.reboot()
                await link.position.next(lambda _: link.reboots > reboots, v.wall(60) + 20, "the reboot seen")
                await link.ekf.next(lambda e: e.position_ok, v.wall(120) + 30, "the EKF using GPS again")
                await v.sleep_sim(10)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        rec.end_run()
    log = read_log(rec.files[0])
    proj = LocalProjection(*v.home_lonlat)
    river = proj.geometry_to_local(v.water).buffer(5.0)  # the river plus a few metres

    def on_river(lat: float, lon: float) -> bool:
        x, y = proj.to_local(lon, lat)
        return bool(river.contains(Point(float(x), float(y))))

    fixes = [m for _lt, m in log["/gps/fix"]]
    assert fixes and all(on_river(f["latitude"], f["longitude"]) for f in fixes)
    valid = [m for _lt, m in log["/depth"] if m["valid"]]
    assert len(valid) >= 10
    off = [m for m in valid if not on_river(m["latitude"], m["longitude"])]
    assert not off, (len(off), off[:3])
    # The reboot did send positions the autopilot did not vouch for; none was used.
    assert rec.status()["unvouched_fixes"] > 0


@pytest.mark.parametrize("speed_mps,gap_s,valid_after", [
    (2.0, 0.9, True),    # a survey boat, a short drop-out: extrapolated 1.8 m
    (80.0, 0.3, False),  # a 20x simulator (4 m/s): 24 m of guessing is not a position
])
def test_extrapolation_is_bounded_by_the_distance_the_boat_went(
        speed_mps: float, gap_s: float, valid_after: bool) -> None:
    from onboard.recorder.placement import Placer

    p = Placer(PlacementSettings())
    for k in range(5):  # fixes at 5 Hz going north
        t_k = T0_MONO_NS + k * 200_000_000
        p.add_fix(t_k, LAT0 + speed_mps * k * 0.2 / M_PER_DEG, LON0, t_k)
    t = T0_MONO_NS + 4 * 200_000_000 + int(gap_s * 1e9)
    placed = p.place(depth_reading(t, 0, 3.0, 0.2))
    assert placed.valid is valid_after, placed.flags
    if valid_after:
        assert "extrapolated" in placed.flags
        assert abs(placed.latitude - (LAT0 + speed_mps * (0.8 + gap_s) / M_PER_DEG)) * M_PER_DEG < 0.01


def test_a_bracket_across_a_long_gap_is_not_a_valid_position() -> None:
    # Two fixes 40 m apart (a 20x simulator's boat under a loaded machine, or a long
    # GPS drop-out at survey speed): a straight line across it may cut a bend's bank.
    from onboard.recorder.placement import Placer

    p = Placer(PlacementSettings())
    p.add_fix(T0_MONO_NS, LAT0, LON0, T0_MONO_NS)
    p.add_fix(T0_MONO_NS + 500_000_000, LAT0 + 40 / M_PER_DEG, LON0, T0_MONO_NS + 500_000_000)
    p.add_fix(T0_MONO_NS + 600_000_000, LAT0 + 40.4 / M_PER_DEG, LON0, T0_MONO_NS + 600_000_000)
    long_ = p.place(depth_reading(T0_MONO_NS + 250_000_000, 0, 3.0, 0.2))
    short = p.place(depth_reading(T0_MONO_NS + 550_000_000, 0, 3.0, 0.2))
    assert not long_.valid and "long_gap" in long_.flags
    assert short.valid and "long_gap" not in short.flags
