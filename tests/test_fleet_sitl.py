"""Two real ArduPilot Rover SITL boats (two instances, e.g. -I0 and -I1) with two real
daemons at once, flying the two plans of ``riverine plan --boats 2`` of the demo reach
(issue 24): SIGKILL one daemon mid-run — the other boat is untouched (still AUTO,
armed, its mission running on, no event of its own) while the killed one's new daemon
re-attaches to its mission; both complete, both boats' logs pass the MCAP doctor, and
``riverine fleet status`` shows both."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from recorder_helpers import mcap_doctor
from test_daemon_mission_e2e import Daemon

from onboard.cli.demo import DEMO_MAP

sitl_mod = pytest.importorskip("support.sitl")
pytestmark = [pytest.mark.slow]

RIVERINE = [sys.executable, "-m", "onboard.cli"]
SPEEDUP = 10.0


def _config(work: Path, url: str, name: str) -> Path:
    cfg = work / "riverine.toml"
    cfg.write_text(f"""version = 1
boat_id = "{name}"

[vehicle]
url = "{url}"
connect_timeout_s = 30

[data]
dir = "{work / 'data'}"
min_free_mb = 50

[control]
socket = "{work / 'control.sock'}"
group = ""

[mission]
arming = "daemon"
""")
    return cfg


def _riverine(*args: str, timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RIVERINE, *args], capture_output=True, text=True, timeout=timeout_s, check=False)


def _wait(d: Daemon, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        st = d.status()
        if pred(st):
            return st
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {st['vehicle']} {st['mission']}"
        time.sleep(0.5)


@pytest.mark.timeout(900)
def test_two_sitl_boats_one_daemon_killed_mid_run(tmp_path: Path) -> None:
    binary = sitl_mod.find_binary()
    if binary is None:
        pytest.skip("no ArduPilot SITL at ../shared/sitl/ardurover")
    out = tmp_path / "reach.plan"
    r = _riverine("plan", str(DEMO_MAP), "--pattern", "lcover", "--spacing", "25", "--boats", "2", "-o", str(out))
    assert r.returncode == 0, r.stderr
    plans = [tmp_path / "reach.boat1.plan", tmp_path / "reach.boat2.plan"]
    homes = []
    for p in plans:
        it = json.loads(p.read_text())["mission"]["items"][0]["params"]
        homes.append((float(it[5]), float(it[4])))
    sitls: list[Any] = []
    daemons: dict[str, Daemon] = {}
    try:
        for home in homes:
            sitls.append(sitl_mod.SitlProcess.start(binary, home=home, speedup=SPEEDUP))
        assert len({s.instance for s in sitls}) == 2
        works = {}
        for name, s in zip(("alpha", "bravo"), sitls, strict=True):
            works[name] = tmp_path / name
            works[name].mkdir()
            daemons[name] = Daemon(works[name], _config(works[name], s.mavsdk_url, name))
        fleet = tmp_path / "fleet.toml"
        fleet.write_text("".join(f'[[boat]]\nname = "{n}"\nsocket = "{daemons[n].sock}"\nplan = "{p}"\n\n'
                                 for n, p in zip(("alpha", "bravo"), plans, strict=True)))
        assert _riverine("fleet", "load", "--fleet", str(fleet), timeout_s=300).returncode == 0
        for d in daemons.values():
            _wait(d, lambda s: s["vehicle"].get("readiness", {}).get("ready"), 240, "ready to start")
        start = _riverine("fleet", "start", "--fleet", str(fleet), timeout_s=400)
        assert start.returncode == 0, start.stdout + start.stderr
        a, b = daemons["alpha"], daemons["bravo"]
        _wait(a, lambda s: s["mission"]["state"] == "running" and s["mission"]["progress"] > 0.2, 300, "20 %")
        before = b.status()
        assert before["mission"]["state"] == "running"

        a.proc.send_signal(signal.SIGKILL)  # no goodbye: the boat flies on in AUTO
        a.proc.wait(30)
        a.log.close()
        a.notify.close()
        # The other boat is untouched: still flying its mission, progress going on.
        after = _wait(b, lambda s: s["mission"]["progress"] > before["mission"]["progress"] + 0.02, 120,
                      "bravo's progress")
        assert after["mission"]["state"] in ("running", "complete")
        assert after["vehicle"]["mode"] in ("AUTO", "HOLD") and after["vehicle"]["armed"] in (True, False)
        if after["mission"]["state"] == "running":
            assert after["vehicle"]["mode"] == "AUTO" and after["vehicle"]["armed"] is True
            assert not any(w in str(after["mission"].get("last_event")) for w in ("interrupt", "override", "abort"))
        view = _riverine("fleet", "status", "--fleet", str(fleet))
        assert view.returncode == 1 and "alpha" in view.stdout and "ERROR" in view.stdout
        bravo_row = [ln for ln in view.stdout.splitlines() if ln.startswith("bravo")]
        assert bravo_row and ("running" in bravo_row[0] or "complete" in bravo_row[0]), view.stdout

        # A new daemon for alpha re-attaches to the mission its autopilot is still flying.
        daemons["alpha"] = a = Daemon(works["alpha"], works["alpha"] / "riverine.toml")
        _wait(a, lambda s: s["mission"]["state"] in ("running", "complete"), 120, "alpha re-attached")
        for d in (a, b):
            _wait(d, lambda s: s["mission"]["state"] == "complete", 600, "the mission's end")
        view = _riverine("fleet", "status", "--fleet", str(fleet))
        assert view.returncode == 0
        rows = view.stdout.splitlines()
        assert rows[1].startswith("alpha") and "complete" in rows[1]
        assert rows[2].startswith("bravo") and "complete" in rows[2]
    finally:
        codes = [d.stop() for d in daemons.values()]
        for s in sitls:
            s.stop()
    assert codes == [0, 0]
    for name in ("alpha", "bravo"):
        logs = [f for f in sorted((tmp_path / name / "data" / "logs").glob("*.mcap")) if "_idle" not in f.name]
        assert logs, name
        for f in logs:
            summary, findings = mcap_doctor(f)
            assert summary["messages"] > 0
            assert not [x for x in findings if x.get("severity") not in ("info", "warning")], (f, findings[:5])
