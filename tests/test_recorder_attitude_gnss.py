"""ATTITUDE, GPS_RAW_INT and MTW from the real autopilot's capture to the log.

The messages are the ones ArduPilot Rover 4.7 sent in ``/work/shared/captures`` (decoded by
pymavlink into the field names MAVSDK's mavlink_direct delivers as JSON); they go through
the link's decoders and the daemon's adapters into a real MCAP file, read back and
validated against the schemas."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, read_log

from drivers.depth import TemperatureReading
from onboard.daemon.recording import attitude_input, fix_input, gnss_raw_input
from onboard.recorder import Recorder, RecorderSettings, schemas
from onboard.vehicle import telemetry as tm

CAPTURE = Path(__file__).resolve().parents[2] / "shared" / "captures" / \
    "ardurover_mavsdk_session_vehicle_to_gcs.tlog"


def capture_messages() -> list[tuple[float, str, dict[str, Any]]]:
    if not CAPTURE.exists():
        pytest.skip(f"no capture at {CAPTURE}")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(CAPTURE), dialect="ardupilotmega")
    out = []
    while True:
        msg = conn.recv_match(type=["ATTITUDE", "GPS_RAW_INT", "GLOBAL_POSITION_INT"])
        if msg is None:
            return out
        d = msg.to_dict()
        out.append((float(getattr(msg, "_timestamp", 0.0)), d.pop("mavpackettype"), d))


def test_the_real_autopilots_gnss_quality_and_attitude_reach_the_log(tmp_path: Path) -> None:
    msgs = capture_messages()
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("capture")
    t0 = msgs[0][0]
    for ts, name, d in msgs:
        mono = T0_MONO_NS + int((ts - t0) * 1e9) + 3_000_000  # 3 ms on the wire
        clock.advance_to(max(clock.mono_ns, mono))
        mono = clock.mono_ns
        # The adapters read the Pi's wall clock: here the test's clock is the Pi's.
        utc = {"t_utc_ns": clock.time_ns()}
        if name == "GLOBAL_POSITION_INT":
            rec.record_fix(replace(fix_input(tm.decode_position(d, mono)), **utc))
        elif name == "ATTITUDE":
            rec.record_attitude(replace(attitude_input(tm.decode_attitude(d, mono)), **utc))
        else:
            rec.record_gnss_raw(replace(gnss_raw_input(tm.decode_gps(d, mono)), **utc))
        rec.tick()
    rec.record_water_temperature(TemperatureReading(1, "SD", 8.0, "$SDMTW,8.0,C*0A", clock.mono_ns,
                                                    clock.time_ns()))
    rec.end_run()
    (path,) = rec.files
    log = read_log(path)
    for topic in ("/attitude", "/gnss/raw", "/water/temperature"):
        v = jsonschema.Draft202012Validator(schemas.TOPICS[topic])
        for _lt, m in log[topic]:
            v.validate(m)
    raw = [m for _lt, m in log["/gnss/raw"]]
    fixed = [m for m in raw if m["fix_type"] >= 3]
    assert fixed, "the capture has fixes"
    # Rover SITL reports an RTK fixed solution with the ellipsoid height and accuracies.
    g = fixed[0]
    assert g["fix_name"] == "rtk_fixed" and g["satellites"] == 10 and g["hdop"] == 1.21
    assert g["alt_ellipsoid_m"] == 60.0 and g["h_acc_m"] == 0.3 and g["v_acc_m"] == 0.3
    assert g["time_boot_ms"] == 9835 and g["t_raw_mono_ns"] is not None
    nofix = [m for m in raw if m["fix_type"] < 3]
    assert nofix and all(m["alt_ellipsoid_m"] is None and m["h_acc_m"] is None for m in nofix)
    att = [m for _lt, m in log["/attitude"]]
    first = msgs[[n for _t, n, _d in msgs].index("ATTITUDE")][2]
    assert att[0]["roll_deg"] == pytest.approx(math.degrees(first["roll"]))
    assert att[0]["heading_deg"] == pytest.approx(math.degrees(first["yaw"]) % 360)
    assert att[0]["time_boot_ms"] == first["time_boot_ms"]
    # Stamped through the fixes' map: the sample's time, not its receipt.
    fixes = [m for _lt, m in log["/gps/fix"]]
    off = fixes[-1]["t_fix_mono_ns"] - fixes[-1]["time_boot_ms"] * 1_000_000
    assert att[-1]["t_att_mono_ns"] == att[-1]["time_boot_ms"] * 1_000_000 + off
    (t,) = [m for _lt, m in log["/water/temperature"]]
    assert t["temperature_c"] == 8.0


def test_gps_raw_int_without_the_extensions_is_null_not_zero() -> None:
    """An autopilot that sends no alt_ellipsoid/h_acc/v_acc (MAVLink 1 length) or Unix time."""
    g = tm.decode_gps({"time_usec": 1_797_210_000_000_000, "fix_type": 5, "lat": 339912758,
                       "lon": -809817001, "alt": 60000, "eph": 80, "epv": 65535,
                       "satellites_visible": 255}, 1)
    r = gnss_raw_input(g)
    assert (r.fix_name, r.time_boot_ms, r.alt_msl_m, r.alt_ellipsoid_m) == ("rtk_float", None, 60.0, None)
    assert (r.h_acc_m, r.v_acc_m, r.vdop, r.satellites, r.hdop) == (None, None, None, None, 0.8)
    assert tm.fix_name(9) == "type_9"
    # Rover SITL at a home altitude of 0: a height of 0 with its accuracies is a height.
    sitl = tm.decode_gps({"fix_type": 6, "alt": 0, "alt_ellipsoid": 0, "h_acc": 300, "v_acc": 300}, 1)
    assert (sitl.alt_ellipsoid_m, sitl.h_acc_m, sitl.v_acc_m) == (0.0, 0.3, 0.3)


def test_the_contract_lists_the_new_topics() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "contracts.md").read_text()
    for topic in ("/attitude", "/gnss/raw", "/water/temperature"):
        assert f"`{topic}`" in doc and schemas.schema_name(topic) in doc
    assert schemas.SURVEY_SETUP_METADATA in doc
    for key in json.loads(json.dumps(list(schemas.GNSS_RAW["required"]))):
        assert f"`{key}`" in doc, key


def test_a_crash_cut_log_keeps_the_new_channels(tmp_path: Path) -> None:
    """Registered at their first message (inside a chunk), they survive a recovery."""
    from test_recorder_channels import write_everything

    from onboard.recorder.recover import recover_unfinished

    src = write_everything(tmp_path / "src", compact=False)  # many small chunks, as a crash leaves
    data = src.read_bytes()
    (tmp_path / "logs").mkdir()
    cut = tmp_path / "logs" / src.name
    cut.write_bytes(data[: len(data) * 2 // 3])
    (rep,) = recover_unfinished(tmp_path / "logs")
    assert rep.messages["/attitude"] > 10 and rep.messages["/gnss/raw"] > 5
    log = read_log(cut)
    for topic in ("/attitude", "/gnss/raw"):
        v = jsonschema.Draft202012Validator(schemas.TOPICS[topic])
        for _lt, m in log[topic]:
            v.validate(m)
