"""Every channel, read back with the mcap reader and validated against its schema."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import jsonschema
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, read_log, sidescan_status

from drivers.depth import TemperatureReading
from onboard.recorder import (
    AttitudeSample,
    GnssRaw,
    GpsTime,
    LogLine,
    MissionEvent,
    PositionFix,
    Recorder,
    RecorderSettings,
    VehicleState,
)
from onboard.recorder.recorder import RecorderLogHandler

# Field names and types as Foxglove publishes them (foxglove/foxglove-sdk,
# schemas/jsonschema/*.json): the Map, Plot and Log panels read these.
FOXGLOVE_REQUIRED = {
    "foxglove.LocationFix": {
        "timestamp": "object", "frame_id": "string", "latitude": "number",
        "longitude": "number", "altitude": "number", "position_covariance": "array",
        "position_covariance_type": None,
    },
    "foxglove.Log": {
        "timestamp": "object", "level": None, "message": "string", "name": "string",
        "file": "string", "line": "integer",
    },
    "foxglove.GeoJSON": {"geojson": "string"},
}
EXPECTED = {
    "/gps/fix": "foxglove.LocationFix",
    "/depth": "riverine.DepthSample",
    "/sidescan/status": "riverine.SidescanStatus",
    "/vehicle/state": "riverine.VehicleState",
    "/mission/events": "riverine.MissionEvent",
    "/log": "foxglove.Log",
    "/track": "foxglove.GeoJSON",
    "/mission/plan": "foxglove.GeoJSON",
    "/attitude": "riverine.Attitude",
    "/gnss/raw": "riverine.GnssRaw",
    "/water/temperature": "riverine.WaterTemperature",
}
SETUP = {"antenna_to_transducer_m": "[1.0, 0.4, 0.3]", "antenna_height_above_waterline_m": "1.2",
         "transducer_draft_m": "0.3", "sounder_sound_speed_mps": "1500.0", "sound_speed_mps": "null",
         "sounder_latency_s": "0.05", "config_version": "1", "source": "test"}
_WP = {"type": "SimpleItem", "command": 16, "frame": 3}
PLAN = json.dumps({"fileType": "Plan", "version": 1, "riverine": {"format_version": 1},
                   "mission": {"items": [{**_WP, "params": [0, 0, 0, 0, 33.8, -80.85, 0]},
                                         {**_WP, "params": [0, 0, 0, 0, 33.801, -80.85, 0]}]},
                   }).encode()


def write_everything(tmp_path: Path, compact: bool = True) -> Path:
    clock = FakeClock()
    rec = Recorder(
        RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, boat_id="congaree-1",
                         config_json='{"boat_id": "congaree-1"}', track_interval_s=1.0,
                         survey_setup=SETUP, compact_finished=compact),
        clock=clock,
    )
    rec.start()
    rec.start_run("r42", PLAN)
    handler = RecorderLogHandler(rec)
    logger = logging.getLogger("test.recorder.channels")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        for k in range(60):  # 6 s at 10 Hz
            mono = T0_MONO_NS + k * 100_000_000
            clock.advance_to(mono)
            utc = clock.time_ns()
            # ATTITUDE at 10 Hz (before the first fix: stamped by receipt), heading through north.
            rec.record_attitude(AttitudeSample(mono, utc, roll_deg=2.0 * (-1) ** k, pitch_deg=-0.5,
                                               heading_deg=(355.0 + k) % 360.0,
                                               time_boot_ms=500_000 + k * 100 - 20))
            if k % 2 == 0:
                # GPS_RAW_INT: RTK fixed after 2 s, time_usec 120 ms behind; none sent at first.
                rtk = k >= 20
                rec.record_gnss_raw(GnssRaw(
                    mono, utc, 6 if rtk else 1, "rtk_fixed" if rtk else "no_fix",
                    33.8 + k * 1e-5, -80.85 + k * 1e-5, time_boot_ms=500_000 + k * 100 - 120,
                    satellites=17 if rtk else None, hdop=0.6 if rtk else None, vdop=None,
                    alt_msl_m=21.5 if rtk else None, alt_ellipsoid_m=-10.2 if rtk else None,
                    h_acc_m=0.014 if rtk else None, v_acc_m=0.021 if rtk else None))
            if k % 10 == 0:
                rec.record_water_temperature(TemperatureReading(k, "SD", 8.0 if k else None,
                                                                "$SDMTW,8.0,C*0A", mono, utc))
            if k % 2 == 0:
                rec.record_fix(PositionFix(mono, utc, 33.8 + k * 1e-5, -80.85 + k * 1e-5, 21.5,
                                           time_boot_ms=500_000 + k * 100))
            rec.record_depth(depth_reading(
                mono, utc, raw=2.5 + k / 100, offset=0.3, source="DPT", talker="SD",
                sentence="$SDDPT,2.5,0.3*6C", latency_s=0.05, temperature_c=14.5,
            ))
            if k % 10 == 0:
                rec.record_gps_time(GpsTime(mono, utc, time_unix_usec=utc // 1000, time_boot_ms=500_000 + k * 100))
                rec.record_sidescan(sidescan_status(mono, utc, True, 15.0, 30.0, "SS_1.xtf", 0x05,
                                                   "$PRVNS,1,15.0,30,SS_1.xtf,05*00"))
                rec.record_vehicle_state(VehicleState(mono, utc, "AUTO", True, 12.4, 77.0, 3, 14, 0.7))
            if k == 5:
                rec.record_event(MissionEvent(mono, utc, "start"))
                logger.warning("mission %s started", "r42")
            if k == 30:
                rec.record_event(MissionEvent(mono, utc, "item_reached", "line 0 start", item=3))
                rec.record_log(LogLine(mono, utc, logging.ERROR, "sonar: checksum", "drivers", "x.py", 7))
            # A reading without depth and one out of range: logged, invalid.
            if k == 40:
                rec.record_depth(depth_reading(mono, utc, None, 0.3, "DBT", sentence="$SDDBT,,f,,M,,F*00"))
                rec.record_depth(depth_reading(mono, utc, 999.0, 0.3, "DBT", sentence="$SDDBT,,f,999,M,,F*00"))
            rec.tick()
    finally:
        logger.removeHandler(handler)
    rec.end_run()
    (path,) = rec.files
    return path


def test_every_channel_reads_back_and_validates(tmp_path: Path) -> None:
    path = write_everything(tmp_path)
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == ""
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert {t: s.name for t, s in topics.items()} == EXPECTED, "Foxglove's names, exactly"
        validators = {}
        for topic, schema in topics.items():
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            validators[topic] = jsonschema.Draft202012Validator(doc)
            if schema.name in FOXGLOVE_REQUIRED:
                want = FOXGLOVE_REQUIRED[schema.name]
                assert set(want) <= set(doc["required"])
                for fld, typ in want.items():
                    if typ is not None:
                        assert doc["properties"][fld]["type"] == typ, (schema.name, fld)
        for c in summary.channels.values():
            assert c.message_encoding == "json"
        last_per_topic: dict[str, int] = {}
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            m = json.loads(msg.data)
            validators[channel.topic].validate(m)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert msg.log_time > 1.7e18, "UTC nanoseconds"
            if "t_mono_ns" in m:
                assert last_per_topic.get(channel.topic, 0) <= m["t_mono_ns"]
                last_per_topic[channel.topic] = m["t_mono_ns"]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["riverine"]["boat_id"] == "congaree-1"
        assert meta["riverine"]["software"].startswith("riverine ")
        assert json.loads(meta["riverine"]["config"]) == {"boat_id": "congaree-1"}
        assert meta["riverine"]["clock_source"] == "system"
        assert meta["riverine.survey_setup"] == SETUP
        assert json.loads(meta["riverine.survey_setup"]["antenna_to_transducer_m"]) == [1.0, 0.4, 0.3]
        (att,) = list(reader.iter_attachments())
        assert att.name == "plan.plan" and att.media_type == "application/json" and att.data == PLAN
    assert set(counts) == set(EXPECTED), f"every channel has messages: {counts}"
    assert counts["/depth"] == 62 and counts["/gps/fix"] == 30
    assert counts["/log"] == 2
    assert counts["/attitude"] == 60 and counts["/gnss/raw"] == 30 and counts["/water/temperature"] == 6


def test_attitude_and_gnss_are_stamped_like_the_fixes(tmp_path: Path) -> None:
    """Timed by the autopilot's clock through the fixes' map, not by receipt."""
    log = read_log(write_everything(tmp_path))
    fixes = [m for _lt, m in log["/gps/fix"]]
    att = [m for _lt, m in log["/attitude"]]
    raw = [m for _lt, m in log["/gnss/raw"]]
    offset = fixes[-1]["t_fix_mono_ns"] - fixes[-1]["time_boot_ms"] * 1_000_000
    a = att[-1]
    assert a["t_att_mono_ns"] == a["time_boot_ms"] * 1_000_000 + offset
    assert att[0]["t_att_mono_ns"] == att[0]["t_mono_ns"], "no map before the first fix: receipt"
    assert all(0 <= m["heading_deg"] < 360 for m in att) and att[5]["heading_deg"] == 0.0
    assert raw[-1]["t_raw_mono_ns"] == raw[-1]["time_boot_ms"] * 1_000_000 + offset
    first, last = raw[0], raw[-1]
    assert first["fix_name"] == "no_fix" and first["alt_ellipsoid_m"] is None and first["h_acc_m"] is None
    assert last["fix_type"] == 6 and last["fix_name"] == "rtk_fixed" and last["satellites"] == 17
    assert (last["alt_ellipsoid_m"], last["h_acc_m"], last["v_acc_m"]) == (-10.2, 0.014, 0.021)
    temps = [m for _lt, m in log["/water/temperature"]]
    assert temps[0]["temperature_c"] is None and temps[1]["temperature_c"] == 8.0
    assert temps[1]["talker"] == "SD" and temps[1]["sentence"].startswith("$SDMTW")


def test_depth_samples_carry_the_contract_fields(tmp_path: Path) -> None:
    path = write_everything(tmp_path)
    with open(path, "rb") as f:
        depth = [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=["/depth"])]
    good = depth[10]
    assert good["depth_m"] == good["raw_depth_m"] + 0.3
    assert good["t_sounding_mono_ns"] == good["t_mono_ns"] - 50_000_000
    assert good["temperature_c"] == 14.5 and good["source"] == "DPT" and good["talker"] == "SD"
    assert good["valid"] and good["flags"] == [] and good["bracket_s"] == 0.2
    no_depth = [d for d in depth if d["sentence"].startswith("$SDDBT,,f,,")]
    assert no_depth[0]["depth_m"] is None and not no_depth[0]["valid"]
    assert no_depth[0]["flags"] == ["no_bottom"]
    deep = [d for d in depth if "999" in d["sentence"]]
    assert deep[0]["flags"] == ["out_of_range"] and not deep[0]["valid"]
    side = [m for _lt, m in read_log(path)["/sidescan/status"]]
    track = [m for _lt, m in read_log(path)["/track"]]
    assert side[0]["errors"] == ["transducer_fault", "over_temperature"] and side[0]["error_mask"] == 5
    line = json.loads(track[-1]["geojson"])
    assert line["geometry"]["type"] == "LineString"
    assert line["geometry"]["coordinates"][0] == [-80.85, 33.8], "GeoJSON is [lon, lat]"
    (plan,) = [json.loads(m["geojson"]) for _lt, m in read_log(path)["/mission/plan"]]
    assert plan["geometry"]["coordinates"] == [[-80.85, 33.8], [-80.85, 33.801]], "the plan's path"


def test_every_flag_the_recorder_or_the_driver_sets_is_in_the_depth_schema() -> None:
    """A flag the schema does not list makes the message invalid for every reader that checks
    (the live view's test caught ``position_not_vouched`` this way)."""
    import re

    from onboard.sensors.depth import DEPTH_FLAGS

    root = Path(__file__).resolve().parents[1]
    set_flags: set[str] = set()
    for rel in ("onboard/recorder/placement.py", "drivers/depth.py"):
        text = (root / rel).read_text()
        set_flags |= set(re.findall(r'flags\.append\("([a-z_]+)"\)', text))
        set_flags |= set(re.findall(r'\["([a-z_]+)"\]\s*$', text, flags=re.M))
    assert {"long_gap", "position_not_vouched", "no_position", "out_of_range"} <= set_flags
    assert set_flags <= set(DEPTH_FLAGS), set_flags - set(DEPTH_FLAGS)
