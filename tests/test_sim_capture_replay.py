"""Replay MAVSDK's side of a real session with ArduPilot Rover 4.7 against the simulator.

The capture (tests/data/ardurover_mavsdk_session_*.tlog, see /work/shared/captures)
holds what mavsdk 4.1 sent and what the real autopilot answered. We send MAVSDK's
messages to the simulator in the same order and at the same times - waiting, where
the real session waited for the autopilot (a waypoint reached, the mission done),
for the simulator to get there too - and compare what comes back: COMMAND_ACKs,
the mission handshake, STATUSTEXT wording, MISSION_CURRENT and HEARTBEAT states,
identity and default stream rates. A cheap guard against drifting from ArduPilot.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from support.inproc import InProcessSim

from onboard.sim.runner import SimConfig
from onboard.sim.telemetry import CAPABILITIES, DEFAULT_STREAMS, FLIGHT_SW_VERSION

DATA = Path(__file__).parent / "data"
TO_VEHICLE = DATA / "ardurover_mavsdk_session_gcs_to_vehicle.tlog"
FROM_VEHICLE = DATA / "ardurover_mavsdk_session_vehicle_to_gcs.tlog"
# Texts whose order and wording we reproduce (boot chatter about IMUs and barometers
# is not simulated).
MISSION_TEXTS = ("Flight plan received", "Throttle armed", "Mission: ", "Reached waypoint #",
                 "Mission Complete", "Throttle disarmed")


def _read(path: Path) -> list[tuple[float, Any]]:
    f = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while True:
        m = f.recv_match()
        if m is None:
            break
        if m.get_type() in ("BAD_DATA",) or m.get_type().startswith("UNKNOWN"):
            continue
        out.append((m._timestamp, m))
    return out


def _lake(tmp: Path, lat: float, lon: float) -> Path:
    """A still-water square lake around the capture's home (the capture is not on our maps)."""
    d = 0.004
    ring = [[lon - d, lat - d], [lon + d, lat - d], [lon + d, lat + d], [lon - d, lat + d], [lon - d, lat - d]]
    doc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {
        "name": "capture_lake", "start_lonlat": [lon - d * 0.9, lat], "end_lonlat": [lon + d * 0.9, lat]},
        "geometry": {"type": "Polygon", "coordinates": [ring]}}]}
    p = tmp / "lake.geojson"
    p.write_text(json.dumps(doc))
    return p


def _is_anchor(m: Any) -> bool:
    return m.get_type() == "STATUSTEXT" and m.text.startswith(("Reached waypoint #", "Mission Complete"))


@pytest.fixture(scope="module")
def replay(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    gcs_msgs = _read(TO_VEHICLE)
    real = _read(FROM_VEHICLE)
    # Both logs come from one TCP tap: one clock. Time 0 = the vehicle's first frame.
    t0_real = real[0][0]
    t0 = t0_real
    # Home as the real autopilot had it when the mission was uploaded (it follows the
    # disarmed vehicle's EKF position until then).
    t_count = next(t for t, m in gcs_msgs if m.get_type() == "MISSION_COUNT")
    home = [m for t, m in real if m.get_type() == "HOME_POSITION" and t < t_count][-1]
    tmp = tmp_path_factory.mktemp("replay")
    lake = _lake(tmp, home.latitude / 1e7, home.longitude / 1e7)
    cfg = SimConfig(map_path=str(lake), listen=[], current_mps=0.0, gps_noise_m=0.0,
                    home=(home.longitude / 1e7, home.latitude / 1e7),
                    depth_link=str(tmp / "depth"), sidescan_link=str(tmp / "sidescan"))
    sim = InProcessSim(cfg)
    # The capture's boat cruised at ~4.7 m/s: SITL's motorboat runs with WP_SPEED 5.
    sim.vehicle.params.set("WP_SPEED", 5.0)
    gcs = sim.gcs()
    # Vehicle anchors: each GCS message waits until the simulator has produced the
    # anchors the real autopilot had produced before that message was sent.
    anchors = [(t, m.text) for t, m in real if _is_anchor(m)]
    shift = 0.0
    for t, m in gcs_msgs:
        rel = t - t0
        due = [text for ta, text in anchors if ta - t0_real <= rel - 0.05 + (t0 - t0_real)]
        mine = [m2.text for m2 in gcs.received("STATUSTEXT") if _is_anchor(m2)]
        extra = 0.0
        while len(mine) < len(due) and extra < 300.0:
            sim.run_until(sim.clock.t + 0.5)
            extra += 0.5
            mine = [m2.text for m2 in gcs.received("STATUSTEXT") if _is_anchor(m2)]
        shift = max(shift, sim.clock.t - rel)
        sim.run_until(rel + shift)
        gcs.send_to_vehicle(m)
    sim.run_until(sim.clock.t + 3.0)
    out = {"real": [m for _, m in real], "real_t": [t - t0_real for t, _ in real],
           "sim": [m for _, m in gcs.inbox], "sim_t": [t for t, _ in gcs.inbox]}
    sim.close()
    return out


# Between 0.7 and 1.4 s the tap recorded corrupted frames (BAD_DATA in the vehicle
# log): one COMMAND_ACK of the real autopilot is lost there.
CORRUPT = (0.7, 1.4)


def _acks(msgs: list[Any], ts: list[float]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m, t in zip(msgs, ts, strict=True)
            if m.get_type() == "COMMAND_ACK" and not CORRUPT[0] <= t <= CORRUPT[1] + 0.1]


def test_command_acks_match_the_real_autopilot(replay: dict[str, Any]) -> None:
    assert _acks(replay["sim"], replay["sim_t"]) == _acks(replay["real"], replay["real_t"])


def test_mission_handshake_uses_mission_request_and_returns_home_at_seq_0(replay: dict[str, Any]) -> None:
    def handshake(msgs: list[Any]) -> list[tuple[Any, ...]]:
        out = []
        for m in msgs:
            t = m.get_type()
            if t in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                out.append((t, m.seq))
            elif t == "MISSION_ACK":
                out.append((t, m.type))
            elif t == "MISSION_COUNT":
                out.append((t, m.count))
            elif t == "MISSION_ITEM_INT":
                out.append((t, m.seq, m.frame, m.command, m.x, m.y))
        return out

    sim, real = handshake(replay["sim"]), handshake(replay["real"])
    assert [x[0] for x in sim].count("MISSION_REQUEST_INT") == 0
    assert sim == real


def test_statustext_wording_and_order(replay: dict[str, Any]) -> None:
    def texts(msgs: list[Any]) -> list[tuple[int, str]]:
        return [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"
                and m.text.startswith(MISSION_TEXTS)]

    assert texts(replay["sim"]) == texts(replay["real"])


def test_mission_current_and_heartbeat_state_sequences(replay: dict[str, Any]) -> None:
    def distinct(seq: list[tuple[int, ...]]) -> list[tuple[int, ...]]:
        return [s for i, s in enumerate(seq) if i == 0 or s != seq[i - 1]]

    def mc(msgs: list[Any]) -> list[tuple[int, ...]]:
        return distinct([(m.seq, m.total, m.mission_state, m.mission_mode) for m in msgs
                         if m.get_type() == "MISSION_CURRENT"])

    def hb(msgs: list[Any]) -> list[tuple[int, ...]]:
        return distinct([(m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status) for m in msgs
                         if m.get_type() == "HEARTBEAT"])

    assert mc(replay["sim"]) == mc(replay["real"])
    assert hb(replay["sim"]) == hb(replay["real"])


def test_identity_matches(replay: dict[str, Any]) -> None:
    real = next(m for m in replay["real"] if m.get_type() == "AUTOPILOT_VERSION")
    sim = next(m for m in replay["sim"] if m.get_type() == "AUTOPILOT_VERSION")
    assert sim.flight_sw_version == real.flight_sw_version == FLIGHT_SW_VERSION
    # Same capabilities except MAVLink FTP, which the simulator does not serve.
    assert sim.capabilities == CAPABILITIES == real.capabilities & ~mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert sim.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert sim.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_unrequested_streams_arrive_at_about_1_hz_like_the_real_port(replay: dict[str, Any]) -> None:
    def rates(msgs: list[Any], ts: list[float], t_lo: float, t_hi: float) -> dict[str, float]:
        c = Counter(m.get_type() for m, t in zip(msgs, ts, strict=True) if t_lo <= t < t_hi)
        return {k: v / (t_hi - t_lo) for k, v in c.items()}

    # 10-40 s: after boot, before the mission (MAVSDK requested no rates in the capture).
    real = rates(replay["real"], replay["real_t"], 10.0, 40.0)
    sim = rates(replay["sim"], replay["sim_t"], 10.0, 40.0)
    names = {mavutil.mavlink.mavlink_map[mid].msgname for mid in DEFAULT_STREAMS}
    for name in names - {"NAV_CONTROLLER_OUTPUT", "POSITION_TARGET_GLOBAL_INT", "LOCAL_POSITION_NED"}:
        assert real.get(name, 0) == pytest.approx(1.0, abs=0.15), name
        assert sim.get(name, 0) == pytest.approx(1.0, abs=0.15), name
    # What the simulator does not send, the real autopilot sent only as sensor chatter.
    missing = set(real) - set(sim)
    assert missing <= {"RAW_IMU", "SCALED_IMU2", "SCALED_IMU3", "SCALED_PRESSURE", "SCALED_PRESSURE2",
                       "AHRS", "AHRS2", "SIMSTATE", "VIBRATION", "RC_CHANNELS_SCALED", "PARAM_VALUE",
                       "STATUSTEXT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"}, missing


def test_timesync_every_10_s(replay: dict[str, Any]) -> None:
    ts = [t for m, t in zip(replay["sim"], replay["sim_t"], strict=True) if m.get_type() == "TIMESYNC"]
    gaps = [b - a for a, b in zip(ts, ts[1:], strict=False)]
    assert gaps and all(9.9 <= g <= 10.1 for g in gaps)
    assert all(m.tc1 == 0 for m in replay["sim"] if m.get_type() == "TIMESYNC")
