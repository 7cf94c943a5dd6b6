"""A mission through the real daemon, socket and CLI, on the simulator.

One simulator, one plan in the water of the bundled Neckar reach; the daemon is a
real process started with a config file. Load, start, pause (the boat must hold
station: LOITER), resume; SIGTERM mid-mission (exit 0, the MCAP file finished,
the boat still surveying in AUTO); a new daemon re-attaches and the mission
completes; the recording has placed soundings.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from executor_plans import demo_reach_plan

from onboard.cli.demo import DEMO_MAP, write_config
from onboard.recorder.catalog import describe, iter_topic

harness = pytest.importorskip("onboard.sim.launcher")

RIVERINE = [sys.executable, "-m", "onboard.cli"]
SPEEDUP = 20.0


class Daemon:
    def __init__(self, work: Path, cfg: Path) -> None:
        self.work = work
        self.sock = work / "control.sock"
        notify_path = work / f"notify-{time.monotonic_ns()}"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(notify_path))
        self.log = open(work / "daemon.log", "ab")
        self.proc = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg)],
                                     stdout=self.log, stderr=subprocess.STDOUT,
                                     env=dict(os.environ, NOTIFY_SOCKET=str(notify_path)))
        self.notify.settimeout(40)
        while b"READY=1" not in self.notify.recv(4096):
            pass

    def cli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([*RIVERINE, *args, "--socket", str(self.sock)],
                              capture_output=True, text=True, timeout=60, check=False)

    def status(self) -> dict[str, Any]:
        out = self.cli("status", "--json")
        assert out.returncode == 0, out.stderr
        return dict(json.loads(out.stdout))

    def wait(self, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if pred(st):
                return st
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}: {st['mission']}")
            time.sleep(0.3)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(30)
        except subprocess.TimeoutExpired:  # the test fails; the daemon must not outlive it
            self.proc.kill()
            self.proc.wait()
            raise
        finally:
            self.log.close()
            self.notify.close()
        return code


def start_sim_and_config(tmp_path: Path, speedup: float = SPEEDUP) -> tuple[Any, Path, Path]:
    """The simulator on the demo river, a daemon config for it (data in tmp_path/data), a plan."""
    plan_path = tmp_path / "reach.plan"
    plan_path.write_text(json.dumps(demo_reach_plan()))
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    sim = harness.SimProcess.start(DEMO_MAP, speedup=speedup, workdir=tmp_path / "sim",
                           home=tuple(props["start_lonlat"]))
    cfg = tmp_path / "riverine.toml"
    write_config(cfg, vehicle_url=sim.mavsdk_url, depth=sim.depth_path,
                 sidescan=sim.sidescan_path, data_dir=tmp_path / "data",
                 socket_path=tmp_path / "control.sock")
    return sim, cfg, plan_path


@pytest.fixture
def sim_and_config(tmp_path: Path) -> Iterator[tuple[Any, Path, Path]]:
    sim, cfg, plan_path = start_sim_and_config(tmp_path)
    try:
        yield sim, cfg, plan_path
    finally:
        sim.stop()


#: The simulator's speed in the test below. Its plan is flown in ~150 s of simulated
#: time: at 20x that was 7.5 s of wall time, and on a loaded CI machine (two SITL missions
#: beside it) the mission completed while the test's CLI calls were still starting, before
#: it could see the resumed run (a race the test lost, not a fault of the daemon).
INTERACTIVE_SPEEDUP = 10.0
MISSION_STATE_COMPLETE = 5  # MAVLink MISSION_STATE


@pytest.mark.timeout(180)
def test_mission_over_the_cli_survives_sigterm_and_completes(tmp_path: Path) -> None:
    # The boat flies on in the simulator's time whatever the test is doing: every moment
    # the test spends while the mission runs is progress it cannot get back. So the run
    # is only looked at while it runs where that is the claim (10 % progress; the resumed
    # run, from the resume command's own reply); everything else is checked while paused
    # (the boat holds station) or after the daemon has gone.
    sim, cfg, plan_path = start_sim_and_config(tmp_path, INTERACTIVE_SPEEDUP)
    try:
        _fly_pause_resume_sigterm_reattach(sim, cfg, plan_path, tmp_path)
    finally:
        sim.stop()


def _fly_pause_resume_sigterm_reattach(sim: Any, cfg: Path, plan_path: Path,
                                       tmp_path: Path) -> None:
    d = Daemon(tmp_path, cfg)
    try:
        load = d.cli("mission", "load", str(plan_path))
        assert load.returncode == 0, load.stderr
        assert "loaded reach.plan" in load.stdout
        d.wait(lambda s: s["mission"]["state"] == "ready", 30, "upload")
        start = d.cli("mission", "start")
        assert start.returncode == 0, start.stderr
        st = d.wait(lambda s: s["mission"]["state"] == "running"
                    and s["mission"]["progress"] > 0.1, 60, "10 % progress")
        assert st["vehicle"]["mode"] == "AUTO" and st["vehicle"]["armed"] is True
        assert st["recorder"]["file"], "a mission start opens its MCAP file"

        pause = d.cli("mission", "pause")
        assert pause.returncode == 0, (pause.stderr, st["mission"]["progress"])
        st = d.wait(lambda s: s["mission"]["state"] == "paused", 10, "pause")
        assert sim.state()["mode"] == "LOITER", "pause holds station on moving water"
        assert st["mission"]["progress"] < 1.0

        watch = d.cli("status", "--watch", "--count", "1")
        assert max(len(ln) for ln in watch.stdout.splitlines()) <= 60
        assert "LOITER armed" in watch.stdout and "depth " in watch.stdout

        resume = d.cli("mission", "resume")
        assert resume.returncode == 0, resume.stderr
        assert "running" in resume.stdout, resume.stdout  # the daemon's state once resumed

        # SIGTERM mid-mission: exit 0, file finished, the boat carries on.
        before = sim.state()
        assert before["mode"] == "AUTO" and before["armed"], before
        assert before["mission_state"] != MISSION_STATE_COMPLETE, "SIGTERM must land mid-mission"
        assert d.stop() == 0
        files = sorted((tmp_path / "data" / "logs").glob("*.mcap"))
        assert files and all(describe(f).complete for f in files), files
        time.sleep(1.0)
        after = sim.state()
        assert after["mode"] == "AUTO" and after["armed"], "the daemon left the boat alone"
        assert after["mission_seq"] >= before["mission_seq"]
        assert (after["x_m"], after["y_m"]) != (before["x_m"], before["y_m"])
    finally:
        if d.proc.poll() is None:
            d.stop()

    # A new daemon re-attaches to the run in progress and sees it through.
    d2 = Daemon(tmp_path, cfg)
    try:
        st = d2.wait(lambda s: s["mission"]["state"] in ("running", "complete"), 30,
                     "re-attach")
        st = d2.wait(lambda s: s["mission"]["state"] == "complete", 90, "completion")
        assert st["recorder"]["events_dropped"] == 0
    finally:
        assert d2.stop() == 0
    files = sorted((tmp_path / "data" / "logs").glob("*.mcap"))
    assert all(describe(f).complete for f in files)
    placed = [m for f in files for _t, m in iter_topic(f, "/depth")
              if m.get("valid") and m.get("latitude") is not None]
    fixes = [m for f in files for _t, m in iter_topic(f, "/gps/fix")]
    assert len(placed) > 50 and len(fixes) > 50
    run_id = st["mission"]["run_id"]
    kinds = {m["kind"] for f in files for _t, m in iter_topic(f, "/mission/events")
             if m["run_id"] == run_id}
    assert {"load", "start", "pause", "resume", "reattached", "complete"} <= kinds, kinds
    # The first daemon left compacting its file to the next start (it stopped
    # mid-mission and came back at once); the next one did it: in large chunks, clean.
    from recorder_helpers import mcap_doctor
    for f in files:
        _summary, findings = mcap_doctor(f)
        assert findings == [], (f.name, findings[:3])


class ThreadedProxy:
    """A :class:`LinkProxy` on its own event loop in a thread (these tests are synchronous):
    a 19200-baud radio between the daemon and the simulator, so that a large upload lasts
    seconds, and the proxy counts what the daemon sends."""

    def __init__(self, host: str, port: int, baud: int) -> None:
        import asyncio
        import threading

        from support.proxy import LinkProxy

        self.proxy = LinkProxy(host, port, baud=baud, sniff=True)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.proxy.start(), self.loop).result(10)

    def close(self) -> None:
        import asyncio

        asyncio.run_coroutine_threadsafe(self.proxy.close(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()


@pytest.mark.timeout(150)
def test_sigterm_during_a_large_mission_upload_exits_cleanly(tmp_path: Path) -> None:
    # The daemon is told to stop while MAVSDK is in the middle of a mission upload (its
    # call holds a thread): it must still exit 0, promptly, with its recording finished.
    # Once this hung for ever (MAVSDK destroyed under the blocked upload thread).
    from executor_plans import make_plan_doc

    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    doc = make_plan_doc(length_m=160, width_m=36, spacing_m=16, margin_m=10,
                        vertex_step_m=1.0, lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2,
                        origin_xy=(-80, -18))
    n_items = len(doc["mission"]["items"])
    assert n_items > 250
    plan_path = tmp_path / "large.plan"
    plan_path.write_text(json.dumps(doc))
    sim = harness.SimProcess.start(DEMO_MAP, speedup=2.0, workdir=tmp_path / "sim",
                                   home=tuple(feature["properties"]["start_lonlat"]))
    radio: ThreadedProxy | None = None
    try:
        host, port = sim.mavsdk_url.split("://", 1)[1].rsplit(":", 1)
        radio = ThreadedProxy(host, int(port), baud=19200)
        cfg = tmp_path / "riverine.toml"
        write_config(cfg, vehicle_url=radio.proxy.url, depth=sim.depth_path,
                     sidescan=sim.sidescan_path, data_dir=tmp_path / "data",
                     socket_path=tmp_path / "control.sock")
        d = Daemon(tmp_path, cfg)
        try:
            load = subprocess.Popen([*RIVERINE, "mission", "load", str(plan_path), "--socket", str(d.sock)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 60
            sent = radio.proxy.sent
            while sent["MISSION_COUNT"] == 0 or sent["MISSION_ITEM_INT"] < 20:
                assert time.monotonic() < deadline, f"no upload under way: {dict(sent)}"
                assert load.poll() is None, load.communicate()
                time.sleep(0.05)
            assert sent["MISSION_ITEM_INT"] < n_items - 50, "SIGTERM must land mid-upload"
            d.proc.send_signal(signal.SIGTERM)
            try:
                code = d.proc.wait(60)
            except subprocess.TimeoutExpired:
                d.proc.kill()
                raise AssertionError("the daemon hung on SIGTERM during a mission upload") from None
            assert code == 0, (tmp_path / "daemon.log").read_text()[-2000:]
            load.communicate(timeout=30)
        finally:
            if d.proc.poll() is None:
                d.proc.kill()
            d.stop()
        files = sorted((tmp_path / "data").rglob("*.mcap"))
        assert all(describe(f).complete for f in files), files
    finally:
        if radio is not None:
            radio.close()
        sim.stop()
