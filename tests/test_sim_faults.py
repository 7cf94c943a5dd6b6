"""Fault injection through the control socket of a real ``riverine sim`` process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from onboard.cli.main import main
from onboard.sim.errors import SimRuntimeError
from onboard.sim.launcher import SimProcess

MAP = Path(__file__).parent / "data" / "rhine_ketsch_mannheim_de.geojson"
M = mavutil.mavlink
SPEEDUP = 10.0


def recv(conn: Any, type_: str, timeout_s: float, pred: Any = None) -> Any:
    """The next ``type_`` message matching ``pred``; ``timeout_s`` is a few simulated
    seconds' worth, raised to 10 s of wall time: a busy machine starves this reader."""
    deadline = time.monotonic() + max(timeout_s, 10.0)
    while time.monotonic() < deadline:
        m = conn.recv_match(type=type_, blocking=True, timeout=0.2)
        if m is not None and (pred is None or pred(m)):
            return m
    raise AssertionError(f"no {type_} within {timeout_s} s")


def command(conn: Any, cmd: int, *p: float) -> int:
    conn.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
    return int(recv(conn, "COMMAND_ACK", 5.0, lambda m: m.command == cmd).result)


def boot_clock_gap(conn: Any, timeout_s: float = 30.0) -> float:
    """The longest silence of a link drop, in the autopilot's own clock (simulated seconds).

    Measured by the messages' ``time_boot_ms``, not by when this process reads them:
    a busy machine delays the reading, not the stamps. Reads until 2 simulated
    seconds of traffic follow a silence of over 2 s."""
    deadline = time.monotonic() + timeout_s
    last_ms: int | None = None
    gap_ms, since_gap_ms = 0, 0
    while gap_ms <= 2000 or since_gap_ms < 2000:
        assert time.monotonic() < deadline, f"no silence then traffic within {timeout_s} s"
        m = conn.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"], blocking=True,
                            timeout=0.2)
        if m is None:
            continue
        if last_ms is not None and m.time_boot_ms > last_ms:
            step = m.time_boot_ms - last_ms
            if step > gap_ms:
                gap_ms, since_gap_ms = step, 0
            else:
                since_gap_ms += step
        last_ms = m.time_boot_ms if last_ms is None else max(last_ms, m.time_boot_ms)
    return gap_ms / 1000


@pytest.fixture(scope="module")
def sim() -> Any:
    with SimProcess.start(MAP, speedup=SPEEDUP) as s:
        yield s


@pytest.fixture(scope="module")
def conn(sim: SimProcess) -> Any:
    c = mavutil.mavlink_connection(sim.pymavlink_url, source_system=250, dialect="ardupilotmega")
    c.wait_heartbeat(timeout=10)
    recv(c, "GPS_RAW_INT", 10.0, lambda m: m.fix_type >= 3)
    yield c
    c.close()


def test_start_up_line_names_everything(sim: SimProcess) -> None:
    info = sim.info
    assert info["event"] == "started" and info["pid"] == sim.proc.pid
    assert info["mavlink"][0]["client_url"].startswith("tcpout://127.0.0.1:")
    assert os.path.islink(sim.depth_path) and os.path.islink(sim.sidescan_path)
    assert os.path.exists(sim.control_path)
    st = sim.state()
    assert [st["true_lon"], st["true_lat"]] == pytest.approx(list(sim.home), abs=1e-6)  # moored
    assert st["depth_m"] > 0.5 and st["mode"] in ("INITIALISING", "MANUAL")


def test_link_drop(sim: SimProcess, conn: Any) -> None:
    sim.control("link_drop", wall_seconds=1.5)
    gap_s = boot_clock_gap(conn)
    assert 14.0 < gap_s < 16.5, f"silent for {gap_s:.1f} simulated s, not 15 (1.5 s at {SPEEDUP:g}x)"
    recv(conn, "HEARTBEAT", 2.0)


def test_gps_loss_ekf_failsafe_holds_and_recovers(sim: SimProcess, conn: Any) -> None:
    assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 5) == 0  # LOITER
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    sim.control("gps_loss", seconds=30)
    recv(conn, "GPS_RAW_INT", 3.0, lambda m: m.fix_type < 3)
    recv(conn, "STATUSTEXT", 3.0, lambda m: m.text == "EKF failsafe")
    recv(conn, "HEARTBEAT", 2.0, lambda m: m.custom_mode == 4)  # HOLD
    sim.control("gps_restore")
    recv(conn, "STATUSTEXT", 3.0, lambda m: m.text == "EKF failsafe cleared")
    recv(conn, "GPS_RAW_INT", 3.0, lambda m: m.fix_type >= 3)


def test_operator_takeover_and_battery_failsafe(sim: SimProcess, conn: Any) -> None:
    sim.control("mode_manual")
    recv(conn, "HEARTBEAT", 2.0, lambda m: m.custom_mode == 0)
    assert sim.state()["armed"]
    sim.control("battery_failsafe")
    t = recv(conn, "STATUSTEXT", 3.0, lambda m: m.text.startswith("Battery 1 is low"))
    assert t.severity == M.MAV_SEVERITY_CRITICAL
    recv(conn, "HEARTBEAT", 2.0, lambda m: m.custom_mode == 11 and m.system_status == M.MAV_STATE_CRITICAL)
    recv(conn, "SYS_STATUS", 2.0, lambda m: m.voltage_battery < 10500)


def test_reboot_is_silent_then_initialising(sim: SimProcess, conn: Any) -> None:
    sim.control("reboot")
    t0 = time.monotonic()
    seen: list[tuple[float, int, int]] = []
    # Until MANUAL follows INITIALISING (a busy machine may deliver them late, never early).
    deadline = t0 + 30.0
    while not any(s[1] == 16 for s in seen) or seen[-1][1] != 0:
        assert time.monotonic() < deadline, f"no INITIALISING then MANUAL after the reboot: {seen}"
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
        if m is not None:
            seen.append((time.monotonic() - t0, m.custom_mode, m.base_mode))
    after = [s for s in seen if s[0] > 0.05]
    assert after and after[0][0] >= 0.25  # 3 simulated s of silence at 10x
    assert after[0][1] == 16 and not after[0][2] & M.MAV_MODE_FLAG_SAFETY_ARMED  # INITIALISING
    assert after[-1][1] == 0  # then MANUAL
    recv(conn, "MISSION_CURRENT", 2.0, lambda m: m.seq == 0)


def test_sounder_hangup_and_reappearance(sim: SimProcess) -> None:
    path = sim.depth_path
    sim.control("sounder_hangup", seconds=5)
    assert not os.path.lexists(path)
    assert sim.state()["sounder"]["present"] is False
    deadline = time.monotonic() + 3.0
    while not os.path.lexists(path) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert os.path.islink(path)
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY)
    try:
        data = b""
        while b"$SDDPT" not in data:
            data += os.read(fd, 4096)
    finally:
        os.close(fd)


def test_sidescan_stops_recording(sim: SimProcess) -> None:
    sim.control("sidescan_stop", errors="02")
    st = sim.state()["sidescan"]
    assert st == {"present": True, "recording": False, "file": "", "errors": "02"}
    sim.control("sidescan_start")
    assert sim.state()["sidescan"]["recording"] is True


def test_scheduled_faults_and_bad_requests(sim: SimProcess) -> None:
    t = sim.state()["t_sim_s"]
    assert sim.request({"cmd": "at", "t_sim_s": t + 2, "fault": "sounder_silent", "seconds": 5})["ok"]
    with pytest.raises(SimRuntimeError, match="unknown cmd"):
        sim.control("explode")
    with pytest.raises(SimRuntimeError, match="unknown fault"):
        sim.request({"cmd": "at", "t_sim_s": 1, "fault": "explode"})


def test_ground_truth_file(sim: SimProcess) -> None:
    recs = sim.truth()
    assert len(recs) > 20
    sent = [r for r in recs if r["sent"]]
    assert sent and all(r["t_mono_ns_sent"] >= r["t_mono_ns_sounding"] for r in sent)
    assert {"lon", "lat", "depth_m", "raw_depth_m", "utc_s", "t_sim_s", "sentence"} <= set(sent[0])


def test_cli_bad_input_exits_2_naming_the_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def run(*args: str) -> tuple[int, str]:
        code = main(["sim", "--depth-link", str(tmp_path / "d"), "--sidescan-link", str(tmp_path / "s"),
                     "--control", str(tmp_path / "c.sock"), *args])
        return code, capsys.readouterr().err

    code, err = run("--map", str(tmp_path / "nope.geojson"))
    assert code == 2 and "nope.geojson" in err
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": []}))
    code, err = run("--map", str(bad))
    assert code == 2 and "bad.geojson" in err and "features" in err
    code, err = run("--map", str(MAP), "--fault", "explode@3")
    assert code == 2 and "--fault" in err
    code, err = run("--map", str(MAP), "--listen", "http://x:1")
    assert code == 2 and "--listen" in err
    code, err = run("--map", str(MAP), "--home", "0,0")
    assert code == 2 and "--home" in err
    # Numbers that would hang, crash or fly backwards later are refused up front.
    for flag, value in (("--speedup", "inf"), ("--max-speed", "-1"), ("--depth-rate", "0"),
                        ("--gps-noise", "nan"), ("--mission-capacity", "-1"), ("--depth-baud", "0"),
                        ("--wind", "nan,90")):
        code, err = run("--map", str(MAP), flag, value)
        assert code == 2 and f"{flag} " in err, (flag, err)
    code, err = run("--map", str(MAP), "--current", "3", "--max-speed", "2.5")  # no way upstream
    assert code == 2 and "--current 3" in err and "--max-speed 2.5" in err, err
    code, err = run("--map", str(MAP), "--truth", str(tmp_path / "no-dir" / "t.jsonl"))
    assert code == 2 and f"directory {tmp_path / 'no-dir'} does not exist" in err


def test_python_m_entry_point_prints_help() -> None:
    r = subprocess.run([sys.executable, "-m", "onboard.sim", "--help"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 0 and "--speedup" in r.stdout and "--depth-link" in r.stdout


def test_several_listen_urls_at_once() -> None:
    udp = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=251, dialect="ardupilotmega")
    port = udp.port.getsockname()[1]
    try:
        with SimProcess.start(MAP, speedup=5, truth=False,
                              listen=["tcpin://127.0.0.1:0", f"udpout://127.0.0.1:{port}"]) as s:
            urls = [e["url"] for e in s.info["mavlink"]]
            assert urls[0].startswith("tcpin://127.0.0.1:") and urls[1] == f"udpout://127.0.0.1:{port}"
            assert udp.wait_heartbeat(timeout=5) is not None
            tcp = mavutil.mavlink_connection(s.pymavlink_url, source_system=250, dialect="ardupilotmega")
            try:
                assert tcp.wait_heartbeat(timeout=5) is not None
                # Each channel gets its own replies.
                tcp.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
                assert recv(tcp, "AUTOPILOT_VERSION", 3.0) is not None
            finally:
                tcp.close()
    finally:
        udp.close()


def test_simulator_exits_when_its_parent_dies(tmp_path: Path) -> None:
    code = (
        f"import sys, time; sys.path.insert(0, {str(Path(__file__).resolve().parent.parent)!r})\n"
        "from onboard.sim.launcher import SimProcess\n"
        f"s = SimProcess.start({str(MAP)!r}, workdir={str(tmp_path)!r}, truth=False)\n"
        "print(s.proc.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(child, 9)
    raise AssertionError("the simulator outlived its parent")
