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

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.cli.demo import DEMO_MAP
from onboard.sim.harness import SimProcess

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


@pytest.mark.timeout(90)
def test_a_starved_simulator_slows_down_instead_of_catching_up_in_blocks() -> None:
    """Stopped for 3 s (a busy machine, SIGSTOP here), a simulator at 60x does not then
    run 180 simulated seconds in one go with its ports silent: its clock slips, as the
    real SITL runs slower than its speed-up when the machine cannot keep up. Before,
    a demo in CI saw its sounder and side-scan silent for 14 s and five uploads fail."""
    import os
    import signal

    sim = SimProcess.start(DEMO_MAP, speedup=60)
    try:
        t0 = float(sim.request({"cmd": "state"}, timeout_s=30)["t_sim_s"])
        os.kill(sim.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(3.0)
        finally:
            os.kill(sim.proc.pid, signal.SIGCONT)
        # The loop's next pass slips the clock; a request answered before it would still
        # see the unslipped time, so wait for that pass.
        time.sleep(2.0)
        st = sim.request({"cmd": "state"}, timeout_s=30)
        # 3 s at 60x would be 180 simulated seconds; at most 1 s of wall is caught up,
        # the rest is let pass unsimulated.
        assert st["slipped_s"] > 90.0, st
        assert float(st["t_sim_s"]) > t0
    finally:
        sim.stop()
