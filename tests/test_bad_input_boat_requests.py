"""Issue 28: a plan too large for the control socket's request limit.

The client (``riverine mission load``) refuses it before connecting, naming the plan
file, its size and the limit (exit 2, nothing sent); the daemon's own reply to an
over-long request names the limit in bytes and MiB. Fails on main: the client sent
the 20 MB plan and printed only ``request longer than 16777216 bytes``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.common import control_protocol

RIVERINE = [sys.executable, "-m", "onboard.cli"]


@pytest.mark.timeout(120)
def test_mission_load_of_a_plan_over_the_request_limit_names_file_size_and_limit(tmp_path: Path) -> None:
    plan = tmp_path / "huge.plan"
    plan.write_text(json.dumps({"fileType": "Plan", "riverine": {"padding": "x" * (17 * 2**20)}}))
    size = plan.stat().st_size
    # No daemon at this socket: the refusal must come before any connection.
    out = subprocess.run([*RIVERINE, "mission", "load", str(plan), "--socket",
                          str(tmp_path / "no-daemon.sock")],
                         capture_output=True, text=True, timeout=100, check=False)
    assert out.returncode == 2, (out.returncode, out.stderr)
    err = out.stderr
    assert str(plan) in err and f"{size} bytes" in err, err
    assert f"{control_protocol.MAX_LINE_BYTES} bytes" in err and "16 MiB" in err, err
    assert "nothing was sent" in err and "Traceback" not in err, err


async def test_the_daemons_reply_names_the_limit(tmp_path: Path) -> None:
    import asyncio

    from onboard.common.config import ControlConfig
    from onboard.daemon.control import ControlServer

    class Handler:
        async def handle(self, cmd: str, req: dict[str, object], peer: object) -> dict[str, object]:
            return {"ok": True}

    srv = ControlServer(ControlConfig(socket=str(tmp_path / "c.sock"), group=""), Handler())  # type: ignore[arg-type]
    await srv.start()
    try:
        reader, writer = await asyncio.open_unix_connection(str(srv.path), limit=1 << 20)
        writer.write(b'{"id": 1, "cmd": "status", "pad": "' + b"x" * (control_protocol.MAX_LINE_BYTES + 10) + b'"}\n')
        await writer.drain()
        reply = json.loads(await asyncio.wait_for(reader.readline(), 60))
        writer.close()
    finally:
        await srv.close()
    assert reply["ok"] is False
    assert f"{control_protocol.MAX_LINE_BYTES} bytes" in reply["error"]
    assert "request limit, 16 MiB" in reply["error"], reply
