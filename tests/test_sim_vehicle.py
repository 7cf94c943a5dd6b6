"""Behaviour of the simulated Rover, driven in-process on a hand-moved clock."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M
from support.inproc import FakeGcs, InProcessSim
from support.missiongen import river_survey

from missions.plans.planfile import DEFAULT_CAPACITY
from onboard.sim.runner import SimConfig

MAP = str(Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson")


@pytest.fixture
def sim(tmp_path: Path) -> Any:
    s = InProcessSim(SimConfig(map_path=MAP, listen=[], depth_link=str(tmp_path / "depth"),
                               sidescan_link=str(tmp_path / "sidescan"), gps_noise_m=0.0))
    yield s
    s.close()


def cmd(gcs: FakeGcs, command: int, *p: float) -> int:
    params = list(p) + [0.0] * (7 - len(p))
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_command_long_message(1, 1, command, 0, *params))
    return int(gcs.wait_for("COMMAND_ACK", 1.0, lambda m: m.command == command).result)


def set_mode(gcs: FakeGcs, mode: int) -> int:
    return cmd(gcs, M.MAV_CMD_DO_SET_MODE, 1, mode)


def upload(gcs: FakeGcs, wps: list[tuple[float, float]], frame: int = 6) -> int:
    items = [(0.0, 0.0)] + wps
    gcs.mark()
    start = len(gcs.inbox)

    def acks() -> list[Any]:
        return [m for _, m in gcs.inbox[start:] if m.get_type() == "MISSION_ACK"]

    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    while not acks():
        m = gcs.wait_for("MISSION_REQUEST", 1.0)
        lat, lon = items[m.seq]
        gcs.send_to_vehicle(M.MAVLink_mission_item_int_message(
            1, 1, m.seq, frame, 16, 0, 1, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), 0, 0))
    return int(acks()[-1].type)


def ready(sim: InProcessSim) -> FakeGcs:
    gcs = sim.gcs()
    sim.run_until(11.0)  # INITIALISING 2 s, GPS fix at 4 s, EKF using GPS at 10 s
    return gcs


def dist(sim: InProcessSim, x: float, y: float) -> float:
    s = sim.sim.boat.state
    return math.hypot(s.x - x, s.y - y)


def test_boots_in_manual_and_refuses_auto_without_a_mission(sim: InProcessSim) -> None:
    gcs = sim.gcs()
    sim.run_until(1.0)
    assert gcs.received("HEARTBEAT")[-1].custom_mode == 16  # INITIALISING
    sim.run_until(6.0)
    assert gcs.received("HEARTBEAT")[-1].custom_mode == 0  # MANUAL
    assert set_mode(gcs, 10) == M.MAV_RESULT_FAILED
    assert "Flight mode change failed" in [t.text for t in gcs.received("STATUSTEXT")]
    assert sim.vehicle.mode == 0


def test_boot_phase_is_the_real_autopilots_refuse_upload_then_arm_then_auto(sim: InProcessSim) -> None:
    # As ArduPilot Rover SITL 4.7 boots (tests/data/sitl_boot.tlog): uploads refused at
    # first, then arming refused with a PreArm text, then arming accepted but AUTO
    # refused until the EKF uses GPS; EKF_STATUS_REPORT 0x400 -> 0xa7 -> 0x33f.
    gcs = sim.gcs()
    sim.run_until(0.5)
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert gcs.wait_for("MISSION_ACK", 1.0).type == M.MAV_MISSION_NO_SPACE
    assert "Only 0 items are supported" in [t.text for t in gcs.received("STATUSTEXT")]
    sim.run_until(5.0)  # a fix, but the pre-arm checks do not pass yet
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any(t.text.startswith("PreArm: ") for t in gcs.received("STATUSTEXT"))
    assert not gcs.received("SYS_STATUS")[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert gcs.received("EKF_STATUS_REPORT")[-1].flags == 0xA7
    wps = river_survey(sim.sim.river, 3, per_line=3, spacing_m=15.0)
    assert upload(gcs, wps) == M.MAV_MISSION_ACCEPTED
    sim.run_until(7.0)
    assert gcs.received("SYS_STATUS")[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert set_mode(gcs, 4) == 0 and cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert set_mode(gcs, 10) == M.MAV_RESULT_FAILED  # no position estimate yet
    assert set_mode(gcs, 5) == M.MAV_RESULT_FAILED  # LOITER neither
    sim.run_until(11.0)
    assert gcs.received("EKF_STATUS_REPORT")[-1].flags == 0x33F
    assert set_mode(gcs, 10) == M.MAV_RESULT_ACCEPTED
    # A reboot is refused while armed unless forced with param6 (param4 is not it).
    assert cmd(gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 20190226) == M.MAV_RESULT_FAILED
    assert cmd(gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, 20190226) == M.MAV_RESULT_ACCEPTED


def test_arming_needs_a_position_estimate_unless_forced(sim: InProcessSim) -> None:
    gcs = sim.gcs()
    sim.run_until(2.5)  # booted, no GPS fix yet
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED
    assert sim.vehicle.armed


def test_hold_drifts_downstream_and_loiter_holds_position(sim: InProcessSim) -> None:
    gcs = ready(sim)
    assert set_mode(gcs, 4) == M.MAV_RESULT_ACCEPTED
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    s = sim.sim.boat.state
    x0, y0 = s.x, s.y
    f = sim.sim.river.field
    fx, fy = f.sample_scalar(f.flow_x, x0, y0), f.sample_scalar(f.flow_y, x0, y0)
    sim.run_until(sim.clock.t + 60.0)
    dx, dy = s.x - x0, s.y - y0
    assert math.hypot(dx, dy) > 15.0  # 0.5 m/s mid-channel current for 60 s
    assert (dx * fx + dy * fy) / math.hypot(dx, dy) > 0.9  # and downstream
    # LOITER: holds where it was switched on, against the current.
    assert set_mode(gcs, 5) == M.MAV_RESULT_ACCEPTED
    x1, y1 = s.x, s.y
    worst = settled = 0.0
    for i in range(120):
        sim.run_until(sim.clock.t + 1.0)
        worst = max(worst, dist(sim, x1, y1))
        if i >= 20:
            settled = max(settled, dist(sim, x1, y1))
    assert worst < 5.0  # it was drifting at 0.5 m/s when LOITER came on
    assert settled < 2.5  # then within about LOIT_RADIUS


def test_mission_runs_reports_items_and_holds_in_auto_at_the_end(sim: InProcessSim) -> None:
    gcs = ready(sim)
    wps = river_survey(sim.sim.river, 6, per_line=3, spacing_m=15.0)
    assert upload(gcs, wps) == M.MAV_MISSION_ACCEPTED
    assert set_mode(gcs, 4) == 0 and cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert set_mode(gcs, 10) == 0
    gcs.wait_for("STATUSTEXT", 300.0, lambda m: m.text == "Mission Complete")
    assert [m.seq for m in gcs.received("MISSION_ITEM_REACHED")] == [1, 2, 3, 4, 5, 6]
    texts = [m.text for m in gcs.received("STATUSTEXT")]
    assert [t for t in texts if t.startswith("Reached waypoint")] == [f"Reached waypoint #{i}" for i in range(1, 7)]
    mc = gcs.wait_for("MISSION_CURRENT", 2.0)
    assert (mc.seq, mc.total, mc.mission_state, mc.mission_mode) == (6, 6, 5, 1)
    assert sim.vehicle.mode == 10  # stays in AUTO, holding position
    lat, lon = wps[-1]
    tx, ty = sim.sim.river.proj.to_local(lon, lat)
    sim.run_until(sim.clock.t + 60.0)
    assert dist(sim, float(tx), float(ty)) < 3.0  # held against the current


def test_mis_done_behave_1_switches_to_loiter(sim: InProcessSim) -> None:
    gcs = ready(sim)
    sim.vehicle.params.set("MIS_DONE_BEHAVE", 1)
    assert upload(gcs, river_survey(sim.sim.river, 2, per_line=2)) == 0
    set_mode(gcs, 4)
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    set_mode(gcs, 10)
    gcs.wait_for("STATUSTEXT", 200.0, lambda m: m.text == "Mission Complete")
    sim.run_until(sim.clock.t + 0.5)
    assert sim.vehicle.mode == 5


def test_disarm_and_reboot_reset_the_mission_to_its_first_item(sim: InProcessSim) -> None:
    gcs = ready(sim)
    wps = river_survey(sim.sim.river, 10, per_line=10)
    assert upload(gcs, wps) == 0
    set_mode(gcs, 4)
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    set_mode(gcs, 10)
    gcs.wait_for("MISSION_ITEM_REACHED", 200.0, lambda m: m.seq == 3)
    # Disarmed in AUTO, Rover keeps its place (AP_Arming_Rover::disarm resets the mission
    # only outside AUTO); re-armed, it goes on to item 4, not back to 1.
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
    assert gcs.wait_for("MISSION_CURRENT", 2.0).seq == 4
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.wait_for("MISSION_ITEM_REACHED", 200.0).seq == 4
    # Disarmed in HOLD: back to the first item; re-armed in AUTO it starts again from 1.
    set_mode(gcs, 4)
    assert cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
    assert gcs.wait_for("MISSION_CURRENT", 2.0).seq == 0
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    set_mode(gcs, 10)
    assert gcs.wait_for("MISSION_ITEM_REACHED", 200.0).seq == 1
    gcs.wait_for("MISSION_ITEM_REACHED", 200.0, lambda m: m.seq == 4)
    assert sim.vehicle.cur == 5
    # A reboot: silent, then INITIALISING, MANUAL, disarmed, item 0, the mission kept.
    assert cmd(gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_FAILED  # armed
    assert cmd(gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, 20190226) == M.MAV_RESULT_ACCEPTED
    n_before = len(gcs.inbox)
    sim.run_until(sim.clock.t + 2.5)
    assert len(gcs.inbox) == n_before  # silent while rebooting
    sim.run_until(sim.clock.t + 5.0)
    assert len(gcs.inbox) > n_before
    assert not sim.vehicle.armed and sim.vehicle.mode == 0
    mc = gcs.wait_for("MISSION_CURRENT", 2.0)
    assert mc.seq == 0 and mc.total == 10


def test_message_intervals_are_clamped_and_can_be_stopped(sim: InProcessSim) -> None:
    gcs = ready(sim)
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT

    def rate(seconds: float) -> float:
        n0 = len(gcs.received("GLOBAL_POSITION_INT"))
        sim.run_until(sim.clock.t + seconds, step_s=0.005)
        return (len(gcs.received("GLOBAL_POSITION_INT")) - n0) / seconds

    assert rate(5.0) == pytest.approx(1.0, abs=0.25)  # unrequested: ~1 Hz
    assert cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 10_000) == M.MAV_RESULT_ACCEPTED
    assert rate(2.0) == pytest.approx(40.0, rel=0.1)  # 10 ms asked, 25 ms given
    assert cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 100_000) == M.MAV_RESULT_ACCEPTED
    assert rate(2.0) == pytest.approx(10.0, rel=0.1)
    assert cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == M.MAV_RESULT_ACCEPTED
    assert rate(3.0) == 0.0
    assert cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0) == M.MAV_RESULT_ACCEPTED
    assert rate(5.0) == pytest.approx(1.0, abs=0.25)
    assert cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000) == M.MAV_RESULT_DENIED
    assert cmd(gcs, 31000, 0) == M.MAV_RESULT_UNSUPPORTED


def test_mission_upload_errors(sim: InProcessSim) -> None:
    gcs = ready(sim)
    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, DEFAULT_CAPACITY + 1, 0))
    assert gcs.wait_for("MISSION_ACK", 1.0).type == M.MAV_MISSION_NO_SPACE
    assert upload(gcs, river_survey(sim.sim.river, 2), frame=M.MAV_FRAME_LOCAL_NED) == \
        M.MAV_MISSION_UNSUPPORTED_FRAME
    assert len(sim.vehicle.missions[0]) == 1  # nothing stored
    # A second ground station is refused while an upload is in progress.
    other = sim.gcs(sysid=246)
    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, 3, 0))
    other.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert other.wait_for("MISSION_ACK", 1.0).type == M.MAV_MISSION_DENIED
    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, 0, 0))  # count 0 clears, ends it
    assert sim.mavlink.uploads == {}
    # Seq 0 is replaced by home whatever was sent there.
    assert upload(gcs, river_survey(sim.sim.river, 2)) == 0
    gcs.send_to_vehicle(M.MAVLink_mission_request_int_message(1, 1, 0, 0))
    home_item = gcs.wait_for("MISSION_ITEM_INT", 1.0)
    lon, lat = sim.vehicle.home
    assert (home_item.x, home_item.y) == (int(round(lat * 1e7)), int(round(lon * 1e7)))
    # A silent uploader: re-requests every second, then gives up.
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, 3, 0))
    for _ in range(100):
        if gcs.received("MISSION_ACK")[-1:] and gcs.received("MISSION_ACK")[-1].type == 15:
            break
        sim.mavlink.uploads[0].last_request_wall -= 1.0 if 0 in sim.mavlink.uploads else 0
        sim.mavlink.protocol_timers()
    assert gcs.received("MISSION_ACK")[-1].type == M.MAV_MISSION_OPERATION_CANCELLED


def test_parameters_list_read_set(sim: InProcessSim) -> None:
    gcs = ready(sim)
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_param_request_list_message(1, 1))
    sim.run_until(sim.clock.t + 0.1)
    values = gcs.received("PARAM_VALUE")
    names = {v.param_id for v in values}
    assert {"WP_SPEED", "WP_RADIUS", "MIS_DONE_BEHAVE", "FS_ACTION", "BATT_FS_LOW_ACT"} <= names
    assert all(v.param_count == len(sim.vehicle.params) for v in values)
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_param_set_message(1, 1, b"WP_RADIUS", 3.0, 9))
    assert gcs.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "WP_RADIUS").param_value == 3.0
    gcs.send_to_vehicle(M.MAVLink_param_request_read_message(1, 1, b"MIS_DONE_BEHAVE", -1))
    assert gcs.wait_for("PARAM_VALUE", 1.0, lambda m: m.param_id == "MIS_DONE_BEHAVE").param_value == 0.0
    gcs.send_to_vehicle(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    assert gcs.wait_for("STATUSTEXT", 1.0).text.startswith("Param write denied")


def test_rtl_goes_home_and_holds_there(sim: InProcessSim) -> None:
    gcs = ready(sim)
    set_mode(gcs, 4)
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    hx, hy = sim.sim.river.proj.to_local(*sim.vehicle.home)
    sim.run_until(sim.clock.t + 60.0)  # drift away in HOLD
    assert dist(sim, float(hx), float(hy)) > 15.0
    assert set_mode(gcs, 11) == 0
    gcs.wait_for("STATUSTEXT", 120.0, lambda m: m.text == "Reached destination")
    sim.run_until(sim.clock.t + 60.0)
    assert dist(sim, float(hx), float(hy)) < 3.0


def test_timesync_is_answered(sim: InProcessSim) -> None:
    gcs = ready(sim)
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_timesync_message(0, 123456789))
    reply = gcs.wait_for("TIMESYNC", 0.1, lambda m: m.ts1 == 123456789)
    assert reply.tc1 == pytest.approx(sim.clock.t * 1e9, rel=1e-3)


def test_wind_pushes_a_drifting_boat_downwind(tmp_path: Path) -> None:
    s = InProcessSim(SimConfig(map_path=MAP, listen=[], depth_link=str(tmp_path / "depth"),
                               sidescan_link=str(tmp_path / "sidescan"), current_mps=0.0,
                               wind=(10.0, 270.0)))  # 10 m/s from the west
    try:
        gcs = ready(s)
        set_mode(gcs, 4)
        cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        st = s.sim.boat.state
        x0, y0 = st.x, st.y
        s.run_until(s.clock.t + 30.0)
        assert st.x - x0 == pytest.approx(0.3 * 30.0, rel=0.05)  # 3 % of the wind, eastwards
        assert abs(st.y - y0) < 0.5
    finally:
        s.close()


def test_gps_raw_updates_at_5_hz_and_lags_the_ekf(sim: InProcessSim) -> None:
    gcs = ready(sim)
    cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GPS_RAW_INT, 50_000)
    cmd(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50_000)
    gcs.mark()
    sim.run_until(sim.clock.t + 4.0, step_s=0.01)
    raw = gcs.received("GPS_RAW_INT")[-60:]
    stamps = sorted({m.time_usec for m in raw})
    gaps = {round((b - a) / 1e6, 2) for a, b in zip(stamps, stamps[1:], strict=False)}
    assert gaps == {0.2}
    assert all(m.fix_type >= 3 and m.satellites_visible >= 6 and m.eph < 200 for m in raw)
    gpi = gcs.received("GLOBAL_POSITION_INT")[-1]
    # Sent together; the GPS solution is 120 ms older than the EKF's output.
    assert 0.1 <= gpi.time_boot_ms / 1000 - raw[-1].time_usec / 1e6 <= 0.35


def test_guided_reposition_goes_there_and_holds(sim: InProcessSim) -> None:
    gcs = ready(sim)
    set_mode(gcs, 4)
    cmd(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    (lat, lon), = river_survey(sim.sim.river, 1, spacing_m=0.0)
    gcs.mark()
    gcs.send_to_vehicle(M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0,
                                                      math.nan, int(lat * 1e7), int(lon * 1e7), 0))
    assert gcs.wait_for("COMMAND_ACK", 1.0).result == M.MAV_RESULT_ACCEPTED
    assert sim.vehicle.mode == 15
    gcs.wait_for("STATUSTEXT", 120.0, lambda m: m.text == "Reached destination")
    tx, ty = sim.sim.river.proj.to_local(lon, lat)
    sim.run_until(sim.clock.t + 30.0)
    assert dist(sim, float(tx), float(ty)) < 3.0
