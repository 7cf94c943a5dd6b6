"""Replay a recorded conversation with the real Rover SITL's boot against the simulator.

``tests/data/sitl_boot_*.tlog`` (recorded by ``tests/record_sitl_session.py`` from
``../shared/sitl``, ArduRover V4.7.0-dev) hold what a ground station sent from the
autopilot's first moment and what it answered: an upload refused while mission
storage is not up, arming refused early, arming accepted but AUTO refused while the
EKF is not using GPS, the normal start once it is, a reboot refused while armed
(without force, and with the force magic in param4 instead of param6).

The simulator boots faster than the SITL (seconds, not ~40 s), in the same order,
so each message is sent when the simulator is in the same boot phase as the real
autopilot was (storage, pre-arm bit, EKF position — read from the real log), and
the answers must match: every COMMAND_ACK and MISSION_ACK result, the texts that
explain a refusal, and the EKF_STATUS_REPORT progression.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from executor_backend import RIVER_MAP, sim_home
from pymavlink import mavutil
from support.inproc import InProcessSim

from onboard.sim.runner import SimConfig

DATA = Path(__file__).parent / "data"
M = mavutil.mavlink


def _read(path: Path) -> list[tuple[float, Any]]:
    f = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while (m := f.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            out.append((m._timestamp, m))
    return out


def _phase(real: list[tuple[float, Any]], t: float) -> int:
    """0 storage not up, 1 up but pre-arm failing, 2 pre-arm ok but no EKF position, 3 ready."""
    before = [m for tm, m in real if tm <= t]
    after = [m for tm, m in real if t < tm <= t + 0.5]
    if any(m.get_type() == "STATUSTEXT" and m.text.startswith("Only 0 items") for m in after):
        return 0
    ekf = [m.flags for m in before if m.get_type() == "EKF_STATUS_REPORT"]
    if ekf and ekf[-1] & 0x10 and not ekf[-1] & 0x80:
        return 3
    pre = [m for m in before if m.get_type() == "SYS_STATUS"]
    if pre and pre[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK:
        return 2
    return 1


def _answers(msgs: list[Any]) -> list[tuple[str, int, int]]:
    return [(m.get_type(), getattr(m, "command", -1), int(getattr(m, "result", getattr(m, "type", -1))))
            for m in msgs if m.get_type() in ("COMMAND_ACK", "MISSION_ACK")]


REFUSAL_TEXTS = ("Only 0 items are supported", "Flight mode change failed")


@pytest.fixture(scope="module")
def replay(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    up = _read(DATA / "sitl_boot_gcs_to_vehicle.tlog")
    real = _read(DATA / "sitl_boot_vehicle_to_gcs.tlog")
    tmp = tmp_path_factory.mktemp("sitl-replay")
    sim = InProcessSim(SimConfig(map_path=str(RIVER_MAP), listen=[], current_mps=0.0, gps_noise_m=0.0,
                                 home=sim_home(), depth_link=str(tmp / "depth"),
                                 sidescan_link=str(tmp / "sidescan")))
    try:
        ap = sim.vehicle
        # Where each boot phase starts and ends on the simulator's clock.
        bounds = [(0.0, ap.storage_t), (ap.storage_t, ap.prearm_t), (ap.prearm_t, ap.ekf_t), (ap.ekf_t, 1e9)]
        gcs = sim.gcs(sysid=255)
        phases = []
        for t, m in up:
            ph = _phase(real, t)
            phases.append(ph)
            lo, hi = bounds[ph]
            target = max(sim.clock.t + 0.05, lo + 0.1)
            assert target < hi, f"the simulator left phase {ph} before {m.get_type()} was due"
            sim.run_until(target)
            gcs.send_to_vehicle(m)
            sim.run_until(sim.clock.t + 0.2 if ph < 3 else sim.clock.t + 1.0)
        sim.run_until(sim.clock.t + 1.0)
        got = [m for _, m in gcs.inbox]
    finally:
        sim.close()
    return {"real": [m for _, m in real], "sim": got, "phases": phases}


def test_the_simulator_answers_the_boot_as_the_real_autopilot_did(replay: dict[str, Any]) -> None:
    assert set(replay["phases"]) == {0, 1, 2, 3}, "the recording covers every boot phase"
    assert _answers(replay["sim"]) == _answers(replay["real"])


def test_refusals_are_explained_in_the_autopilots_words(replay: dict[str, Any]) -> None:
    def texts(msgs: list[Any]) -> list[str]:
        return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]

    real, sim = texts(replay["real"]), texts(replay["sim"])
    for t in REFUSAL_TEXTS:
        assert (t in real) and (t in sim), t
    # The early arming refusal is an "Arm:"/"PreArm:" text on both (the reason differs:
    # the SITL's IMUs are still settling; the simulator says it has no position).
    assert any(t.startswith(("Arm: ", "PreArm: ")) for t in real)
    assert any(t.startswith(("Arm: ", "PreArm: ")) for t in sim)


def test_ekf_status_goes_through_the_same_states(replay: dict[str, Any]) -> None:
    def progression(msgs: list[Any]) -> list[int]:
        out: list[int] = []
        for m in msgs:
            if m.get_type() == "EKF_STATUS_REPORT" and m.flags != 0 and (not out or out[-1] != m.flags):
                out.append(m.flags)
        return out

    assert progression(replay["real"]) == progression(replay["sim"]) == [0x400, 0xA7, 0x33F]
