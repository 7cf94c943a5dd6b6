"""A refused ``riverine mission start`` leaves the boat disarmed — through the real
daemon and CLI, on both backends (the simulator and a real ArduPilot Rover SITL).

Issue 11: on the real autopilot, the daemon's start armed the boat, AUTO was refused,
and the boat was left armed in HOLD. Both orders of failure, each made to happen at its
exact step by the operator's GCS (mixed in by the test's proxy) as the daemon's own
command goes out: arming refused (BATT_ARM_VOLT raised as the daemon asks for HOLD),
and a refusal after the daemon armed (the mission cleared as it sets the current item).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from executor_backend import vehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_daemon_mission_e2e import Daemon

pytestmark = [pytest.mark.slow, pytest.mark.sitl]


def _config(tmp_path: Path, url: str) -> Path:
    # No sensors: what is under test is the daemon's start, on any autopilot.
    cfg = tmp_path / "riverine.toml"
    cfg.write_text(f"""version = 1
boat_id = "refused-start"

[vehicle]
url = "{url}"
connect_timeout_s = 30

[data]
dir = "{tmp_path / 'data'}"
min_free_mb = 50

[control]
socket = "{tmp_path / 'control.sock'}"
group = ""

[mission]
arming = "daemon"
""")
    return cfg


async def _wait(d: Daemon, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while True:
        st = await asyncio.to_thread(d.status)
        if pred(st):
            return st
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError(f"timed out waiting for {what}: {st['vehicle']} {st['mission']}")
        await asyncio.sleep(0.3)


@pytest.mark.timeout(240)
async def test_a_refused_mission_start_over_the_cli_leaves_the_boat_disarmed(tmp_path: Path) -> None:
    async with vehicle(tmp_path) as v:
        plan_path = tmp_path / "survey.plan"
        plan_path.write_text(json.dumps(v.plan_doc()))
        d = await asyncio.to_thread(Daemon, tmp_path, _config(tmp_path, v.url))
        try:
            load = await asyncio.to_thread(d.cli, "mission", "load", str(plan_path))
            assert load.returncode == 0, load.stderr
            # A cold autopilot (a SITL just started): wait for its own readiness.
            await _wait(d, lambda s: s["vehicle"].get("readiness", {}).get("ready"), 90, "ready to start")

            def on_hold(msg: Any) -> None:  # arming refused: BATT_ARM_VOLT raised just before
                if msg.get_type() == "COMMAND_LONG" and msg.command == 176 and int(msg.param2) == 4:
                    v.set_param("BATT_ARM_VOLT", 99.0)
                    v.proxy.on_sent = None

            v.proxy.on_sent = on_hold
            start = await asyncio.to_thread(d.cli, "mission", "start")
            assert start.returncode != 0 and "refused arm" in start.stderr, (start.returncode, start.stderr)
            await v.sleep_sim(3)
            st = await asyncio.to_thread(d.status)
            assert st["vehicle"]["armed"] is False and st["mission"]["state"] == "ready"
            arms = v.proxy.sent["COMMAND_LONG:400"]

            v.set_param("BATT_ARM_VOLT", 0.0)
            await _wait(d, lambda s: s["vehicle"]["readiness"]["ready"], v.wall(30) + 60, "ready again")

            def on_current(msg: Any) -> None:  # armed, then the mission is gone: refused after arming
                if msg.get_type() == "COMMAND_LONG" and msg.command == 224:
                    v.proxy.inject(mavlink.MAVLink_mission_clear_all_message(1, 1, 0).pack(v._operator()))
                    v.proxy.on_sent = None

            v.proxy.on_sent = on_current
            start = await asyncio.to_thread(d.cli, "mission", "start")
            assert start.returncode != 0 and "refused" in start.stderr, (start.returncode, start.stderr)
            assert v.proxy.sent["COMMAND_LONG:400"] == arms + 2, "armed once, disarmed once"
            await _wait(d, lambda s: s["vehicle"]["armed"] is False, 10, "disarmed after the refusal")
            await v.sleep_sim(5)
            st = await asyncio.to_thread(d.status)
            assert st["vehicle"]["armed"] is False, "the boat is left disarmed"
            assert st["mission"]["state"] == "ready"
        finally:
            code = await asyncio.to_thread(d.stop)
        assert code == 0
