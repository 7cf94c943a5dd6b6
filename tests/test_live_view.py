"""The live view: a plain WebSocket client speaking the Foxglove WebSocket protocol to the
real daemon during a simulated mission gets fixes, soundings and the plan, each
valid against the same JSON schema as in the MCAP log.

Real parts: the simulator, the daemon process, the foxglove-sdk server, the
``websockets`` client over a real localhost TCP socket. The daemon picks a free
port (``live.port = 0``) and says which in ``riverine status --json``.
"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from recorder_helpers import mcap_doctor
from test_daemon_mission_e2e import Daemon, sim_and_config  # noqa: F401  (a fixture)

from onboard.recorder import schemas

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

# The Foxglove WebSocket protocol: foxglove-sdk >= 0.9 names it "foxglove.sdk.v1", the
# same protocol as "foxglove.websocket.v1" under a new name; a client offers both.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
WANTED = ("/gps/fix", "/depth", "/mission/plan", "/vehicle/state")
#: How many of each a client must see: the plan is latched (one), the vehicle state
#: comes once a second of wall time (the recorder's state_interval_s), fixes and
#: soundings at the simulator's rate.
ENOUGH = {"/gps/fix": 20, "/depth": 20, "/mission/plan": 1, "/vehicle/state": 3}


async def _listen(url: str, seconds: float) -> tuple[dict[str, Any], dict[str, list[tuple[int, Any]]]]:
    """Subscribe to WANTED; collect (log_time, message) per topic until each has enough."""
    got: dict[str, list[tuple[int, Any]]] = {t: [] for t in WANTED}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, open_timeout=20) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict[str, Any]] = {}
        by_sub: dict[int, str] = {}
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    subs = []
                    for ch in op["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in WANTED:
                            sub_id = len(by_sub) + 1
                            by_sub[sub_id] = ch["topic"]
                            subs.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            assert frame[0] == 0x01, f"binary opcode {frame[0]}: expected message data"
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            got[by_sub[sub_id]].append((log_time, json.loads(frame[13:])))
            if all(len(v) >= ENOUGH[t] for t, v in got.items()):
                break
    return channels, got


@pytest.mark.timeout(170)
def test_a_foxglove_client_sees_the_survey_live(
        sim_and_config: tuple[Any, Path, Path], tmp_path: Path) -> None:  # noqa: F811
    _sim, cfg, plan_path = sim_and_config
    with cfg.open("a") as f:
        f.write("\n[live]\nenabled = true\nport = 0\n")
    d = Daemon(tmp_path, cfg)
    try:
        live = d.status()["live"]
        assert live["enabled"] and live["url"].startswith("ws://127.0.0.1:"), live
        assert d.cli("mission", "load", str(plan_path)).returncode == 0
        d.wait(lambda s: s["mission"]["state"] == "ready", 30, "upload")
        assert d.cli("mission", "start").returncode == 0
        d.wait(lambda s: s["mission"]["state"] == "running", 60, "start")
        # A client joining mid-mission: the plan is latched, fixes and soundings stream.
        channels, got = asyncio.run(_listen(live["url"], 60))
    finally:
        assert d.stop() == 0

    # The same topics and schemas as the MCAP log.
    assert set(channels) == set(schemas.TOPICS)
    for topic, ch in channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == schemas.schema_name(topic)
        assert json.loads(ch["schema"]) == schemas.TOPICS[topic]
    for topic in WANTED:
        assert len(got[topic]) >= ENOUGH[topic], (topic, len(got[topic]))
        validator = jsonschema.Draft202012Validator(schemas.TOPICS[topic])
        for _log_time, msg in got[topic]:
            validator.validate(msg)
    depth = [m for _t, m in got["/depth"]]
    assert any(m["valid"] and m["latitude"] is not None for m in depth), depth[:3]
    plan = json.loads(got["/mission/plan"][0][1]["geojson"])
    assert plan["geometry"]["type"] == "LineString" and len(plan["geometry"]["coordinates"]) > 3
    # log_time is UTC ns (the MCAP's), close to the fix's own timestamp.
    t, fix = got["/gps/fix"][-1]
    assert abs(t - (fix["timestamp"]["sec"] * 10**9 + fix["timestamp"]["nsec"])) < 5 * 10**9
    # The file recorded meanwhile is as clean as without the live view.
    files = sorted((tmp_path / "data" / "logs").glob("*.mcap"))
    assert files
    for f in files:
        _summary, findings = mcap_doctor(f)
        assert findings == [], (f, findings[:3])  # compacted when finished (compact.py)


def test_the_recorder_tap_streams_between_missions_too(tmp_path: Path) -> None:
    """With no file open (before a mission), fixes and soundings still reach the live view."""
    from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading

    from onboard.recorder import PositionFix, Recorder, RecorderSettings

    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    seen: list[tuple[str, int, dict[str, Any]]] = []
    rec.tap = lambda topic, log_time, msg: seen.append((topic, log_time, msg))
    rec.start()
    for k in range(20):
        t = T0_MONO_NS + k * 100_000_000
        clock.advance_to(t)
        if k % 2 == 0:
            rec.record_fix(PositionFix(t, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0))
        rec.record_depth(depth_reading(t, clock.time_ns(), 3.0, 0.2, "DPT", sentence=str(k)))
        rec.tick()
    assert rec.path is None and rec.files == [], "nothing recorded: no mission"
    topics = [t for t, _lt, _m in seen]
    assert topics.count("/gps/fix") == 10 and topics.count("/depth") >= 18
    for topic, _lt, msg in seen:
        jsonschema.Draft202012Validator(schemas.TOPICS[topic]).validate(msg)
