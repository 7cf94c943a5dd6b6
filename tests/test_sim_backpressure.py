"""A client that falls behind finds the simulator's replies near the front of the queue.

ArduPilot sends a stream message only when the port has room for it, so a
MISSION_REQUEST or COMMAND_ACK waits behind little. The simulator used to queue
telemetry (sped up 60x: hundreds of kB a second) until its 256 kB backlog and the
kernel's autotuned buffer were full: a daemon starved of CPU for a few seconds then
found its replies behind ~1.8 MB of old telemetry, and MAVSDK's mission upload timed
out five times running in CI. Over a real TCP socket to a real simulator process.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.cli.demo import DEMO_MAP
from onboard.sim.launcher import SimProcess

STREAMS = (33, 24, 30, 74, 1, 125, 147)  # GLOBAL_POSITION_INT, GPS_RAW_INT, ATTITUDE, VFR_HUD, ...


@pytest.mark.timeout(90)
def test_a_reply_waits_behind_little_telemetry_when_the_client_was_starved() -> None:
    sim = SimProcess.start(DEMO_MAP, speedup=60)
    try:
        host, port = sim.mavsdk_url.split("://", 1)[1].rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 64 * 1024)  # a client's own buffer, pinned
            mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
            s.sendall(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
            for mid in STREAMS:  # 50 Hz each, in the simulator's sped-up time
                s.sendall(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / 50, 0, 0, 0, 0, 0).pack(mav))
            time.sleep(3.0)  # the client is starved: it reads nothing
            s.sendall(mavlink.MAVLink_param_request_read_message(1, 1, b"WP_SPEED", -1).pack(mav))
            dec = mavlink.MAVLink(None)
            dec.robust_parsing = True
            ahead = 0
            reply = None
            deadline = time.monotonic() + 40
            while reply is None and time.monotonic() < deadline:
                data = s.recv(65536)
                assert data, "the simulator closed the link"
                msgs = dec.parse_buffer(data) or []
                reply = next((m for m in msgs if m.get_type() == "PARAM_VALUE"), None)
                if reply is None:
                    ahead += len(data)
            assert reply is not None, "no PARAM_VALUE for WP_SPEED"
            # What is ahead is the client's own receive buffer (64 kB, doubled by Linux),
            # the simulator's small socket buffer and its 8 kB stream limit; it was 1.8 MB.
            assert ahead < 400 * 1024, f"{ahead / 1024:.0f} kB of telemetry ahead of the reply"
            # The streams go on once the client reads again, every one of them (those
            # skipped go first next time: none starves behind the others).
            seen: dict[str, int] = {}
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                for m in dec.parse_buffer(s.recv(65536)) or []:
                    seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
            for kind in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD", "SYS_STATUS"):
                assert seen.get(kind, 0) > 20, f"{kind}: {seen.get(kind, 0)} in 2 s after the reply ({seen})"
    finally:
        sim.stop()


def test_catching_up_comes_in_slices_with_nothing_skipped(tmp_path: Path) -> None:
    # A simulator far behind (a starved machine) used to run up to 10,000 events before
    # it served its sockets and ptys again: seconds of silence at 60x on a busy two-core
    # machine (14 s in a CI demo). Now a pass stops after a slice of wall time, physics at
    # its last event, and the next pass goes on from there.
    from support.inproc import InProcessSim

    from onboard.sim.runner import SimConfig

    s = InProcessSim(SimConfig(map_path=str(DEMO_MAP), listen=[], depth_link=str(tmp_path / "depth"),
                               sidescan_link=str(tmp_path / "sidescan")))
    try:
        gcs = s.gcs()
        s.run_until(5.0)  # booted, streaming
        t = 305.0
        s.clock.t = t  # 300 simulated s behind
        slices = 0
        while not s.sim.run_due(t, time.monotonic() + 0.005):
            slices += 1
            assert 5.0 < s.sim.t_phys < t  # physics stopped where the slice did, not jumped ahead
        assert slices >= 2, "300 s of catching up fitted in one 5 ms slice?"
        assert s.sim.t_phys == pytest.approx(t)
        # Every 1 Hz GPS_RAW_INT of the 300 s went out, in order: the slices skipped nothing.
        times = [m.time_usec for m in gcs.received("GPS_RAW_INT")]
        assert len(times) >= 300 and times == sorted(times)
    finally:
        s.close()
