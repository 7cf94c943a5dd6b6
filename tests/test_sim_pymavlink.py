"""Acceptance: plain pymavlink flies the same 200-waypoint mission.

Speaks the protocols by hand, the way a ground station without MAVSDK does: mission
upload answering MISSION_REQUEST / MISSION_REQUEST_INT, DO_SET_MODE, arming,
MISSION_START, MISSION_ITEM_REACHED for every item, MISSION_CURRENT to completion.
Runs on both backends (conftest.py): the simulator and a real ArduPilot Rover SITL;
the wall-time budget follows the backend's real speed.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from support.backends import backend
from support.missiongen import open_water_survey, river_survey

from onboard.sim.river import River

MAP = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
N_WAYPOINTS = 200
SPEEDUP = 50
#: Simulated seconds the mission may take (Rover slows in its corners; 10 m legs at 4 m/s).
MISSION_BUDGET_SIM_S = 1500.0
M = mavutil.mavlink
pytestmark = pytest.mark.sitl


def _recv(conn: Any, types: str | list[str], timeout_s: float, pred: Any = None) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"no {types} within {timeout_s} s")
        m = conn.recv_match(type=types, blocking=True, timeout=min(left, 0.5))
        if m is not None and (pred is None or pred(m)):
            return m


def _command(conn: Any, cmd: int, *params: float, timeout_s: float = 5.0) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = _recv(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == cmd)
    return int(ack.result)


def _set_param(conn: Any, name: str, value: float) -> None:
    conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    _recv(conn, "PARAM_VALUE", 5.0, lambda m: m.param_id == name and abs(m.param_value - value) < 1e-3)


def _set_mode(conn: Any, mode: int) -> None:
    assert _command(conn, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode) == M.MAV_RESULT_ACCEPTED
    _recv(conn, "HEARTBEAT", 5.0, lambda m: m.custom_mode == mode)


@pytest.mark.timeout(240)
def test_pymavlink_flies_200_item_mission_to_completion(riverine_backend: str) -> None:
    # SITL: 20x, not 50x. Its mission protocol re-requests items on simulated-time
    # timeouts, and at 50x this Python loop answered late (MAV_MISSION_INVALID_SEQUENCE).
    with backend(MAP, kind=riverine_backend, speedup=SPEEDUP if riverine_backend == "sim" else 20) as be:
        # For the flight itself, from MISSION_START (an upload on a busy machine is slow
        # but not the claim; the test's own timeout bounds it).
        wall_budget_s = float(os.environ.get("RIVERINE_SITL_TIMEOUT", "0")) or \
            MISSION_BUDGET_SIM_S / be.speedup + 30
        conn = mavutil.mavlink_connection(be.pymavlink_url, source_system=250, source_component=190,
                                          dialect="ardupilotmega", autoreconnect=False)
        try:
            hb = conn.wait_heartbeat(timeout=15)
            assert hb is not None, f"no heartbeat on {be.pymavlink_url}"
            assert hb.type == M.MAV_TYPE_SURFACE_BOAT and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
            # Position and home first, as a ground station would wait for them.
            _recv(conn, "GPS_RAW_INT", 30.0, lambda m: m.fix_type >= 3)
            assert _command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
            home = _recv(conn, "HOME_POSITION", 10.0)
            conn.mav.param_set_send(1, 1, b"WP_SPEED", 4.0, M.MAV_PARAM_TYPE_REAL32)
            pv = _recv(conn, "PARAM_VALUE", 5.0, lambda m: m.param_id == "WP_SPEED")
            assert pv.param_value == pytest.approx(4.0)
            # A telemetry rate request (Rover clamps to 25 ms at the fastest).
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                            200_000) == M.MAV_RESULT_ACCEPTED

            lat0, lon0 = home.latitude / 1e7, home.longitude / 1e7
            wps = river_survey(River.load(MAP), N_WAYPOINTS) if be.is_sim or be.sitl is not None else \
                open_water_survey(lat0, lon0, N_WAYPOINTS)
            items = [(0, M.MAV_FRAME_GLOBAL, home.latitude, home.longitude)] + [
                (k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, int(round(lat * 1e7)), int(round(lon * 1e7)))
                for k, (lat, lon) in enumerate(wps, start=1)]
            if be.sitl is not None:
                # ArduPilot's mission-protocol timeouts run on simulated time: at 20x this
                # Python loop is too slow for them (MAV_MISSION_OPERATION_CANCELLED). A
                # ground station talks to a real boat at 1x; so does this upload.
                _set_param(conn, "SIM_SPEEDUP", 1.0)
            conn.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
            while True:
                # Generous: the autopilot re-requests (or cancels) on its own timers; a busy
                # machine stalled the simulator > 5 s once in a cold-SITL run beside it.
                req = _recv(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 20.0)
                if req.get_type() == "MISSION_ACK":
                    if req.type == M.MAV_MISSION_INVALID_SEQUENCE:
                        # ArduPilot re-requests an item it waited for too long (its timeout
                        # runs on simulated time: at a speed-up, soon); the answer to the
                        # duplicate request is then out of sequence: it says so, and goes on.
                        continue
                    assert req.type == M.MAV_MISSION_ACCEPTED, f"upload refused: {req.type}"
                    break
                seq, frame, x, y = items[req.seq]
                conn.mav.mission_item_int_send(1, 1, seq, frame, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                               0, 0, 0, 0, x, y, 0.0, M.MAV_MISSION_TYPE_MISSION)

            if be.sitl is not None:
                _set_param(conn, "SIM_SPEEDUP", be.sitl.speedup)
            _set_mode(conn, 4)  # HOLD: Rover boots in MANUAL
            assert _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            _set_mode(conn, 10)  # AUTO
            assert _command(conn, M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED

            reached: list[int] = []
            positions = 0
            deadline = time.monotonic() + wall_budget_s
            state = None
            while time.monotonic() < deadline:
                m = conn.recv_match(type=["MISSION_ITEM_REACHED", "MISSION_CURRENT", "GLOBAL_POSITION_INT"],
                                    blocking=True, timeout=0.5)
                if m is None:
                    continue
                if m.get_type() == "MISSION_ITEM_REACHED":
                    reached.append(m.seq)
                elif m.get_type() == "GLOBAL_POSITION_INT":
                    positions += 1
                elif m.mission_state == M.MISSION_STATE_COMPLETE:
                    state = m
                    break
            assert state is not None, f"mission not complete within {wall_budget_s} s; reached {len(reached)}"
            assert reached == list(range(1, N_WAYPOINTS + 1))
            assert state.seq == N_WAYPOINTS and state.total == N_WAYPOINTS  # total = last seq
            assert state.mission_mode == 1  # still in AUTO, holding position
            assert positions > 0
            assert _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
            # Disarmed in AUTO, Rover keeps its mission where it is (AP_Arming_Rover::disarm
            # resets it only outside AUTO): MISSION_CURRENT stays at the last item, as
            # measured on Rover SITL 4.7, on both backends.
            seqs: list[int] = []
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                m = conn.recv_match(type="MISSION_CURRENT", blocking=True, timeout=0.5)
                if m is not None:
                    seqs.append(m.seq)
            assert seqs and set(seqs) == {N_WAYPOINTS}, f"MISSION_CURRENT after disarm: {seqs[-10:]}"
            _recv(conn, "HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1 and not m.base_mode & 128)
        finally:
            conn.close()
