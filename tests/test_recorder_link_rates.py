"""The daemon's link asks for ATTITUDE and GPS_RAW_INT at the rates the corrections need,
and the autopilot sends them: on the simulator and on the real ArduPilot Rover SITL."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from recorder_helpers import read_log

from onboard.daemon.recording import attitude_input, fix_input, gnss_raw_input
from onboard.recorder import Recorder, RecorderSettings, schemas
from onboard.vehicle.link import LinkConfig


@pytest.mark.sitl
@pytest.mark.timeout(180)
async def test_attitude_at_10_hz_and_raw_gnss_reach_the_log(tmp_path: Path, riverine_backend: str) -> None:
    from executor_backend import vehicle

    speedup = 5.0
    daemon_rates = dict(LinkConfig(url="tcpout://127.0.0.1:1").rates_hz)
    async with vehicle(tmp_path, speedup=speedup) as v, v.link(rates_hz=daemon_rates) as link:
        rec = Recorder(RecorderSettings(logs_dir=tmp_path / "logs", min_free_bytes=0))
        rec.start()
        rec.start_run("rates")
        att: list[int] = []
        gps: list[int] = []

        async def positions() -> None:
            async for p in link.position.stream():
                rec.record_fix(fix_input(p, link.position_vouched()))

        async def attitudes() -> None:
            async for a in link.attitude.stream():
                att.append(a.time_boot_ms)
                rec.record_attitude(attitude_input(a))

        async def raws() -> None:
            async for g in link.gps.stream():
                if g.time_boot_ms is not None:
                    gps.append(g.time_boot_ms)
                rec.record_gnss_raw(gnss_raw_input(g))

        tasks = [asyncio.create_task(f()) for f in (positions, attitudes, raws)]
        await asyncio.sleep(1.0)  # the rates requested at connect have taken effect
        att.clear()
        gps.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30.0 / speedup:
            rec.tick()
            await asyncio.sleep(0.05)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        rec.end_run()
    span_s = (att[-1] - att[0]) / 1000
    assert span_s > 10
    att_hz = (len(att) - 1) / span_s
    gps_hz = (len(gps) - 1) / ((gps[-1] - gps[0]) / 1000)
    print(f"{riverine_backend}: ATTITUDE {att_hz:.2f} Hz, GPS_RAW_INT {gps_hz:.2f} Hz "
          f"(autopilot time, {span_s:.0f} s)")
    assert att_hz >= 9.5, f"ATTITUDE at {att_hz:.2f} Hz"
    assert np.percentile(np.diff(att), 95) <= 150
    assert gps_hz >= 4.5, f"GPS_RAW_INT at {gps_hz:.2f} Hz"
    (path,) = rec.files
    log = read_log(path)
    for topic in ("/attitude", "/gnss/raw"):
        val = jsonschema.Draft202012Validator(schemas.TOPICS[topic])
        for _lt, m in log[topic]:
            val.validate(m)
    raw = [m for _lt, m in log["/gnss/raw"] if m["fix_type"] >= 3]
    assert raw and all(m["h_acc_m"] is not None and m["v_acc_m"] is not None for m in raw)
    if riverine_backend == "sitl":
        # Rover SITL: RTK fixed with an ellipsoid height (as in the capture).
        assert raw[-1]["fix_name"] == "rtk_fixed" and raw[-1]["alt_ellipsoid_m"] is not None
    print(json.dumps(raw[-1]))
