"""No event lost across a daemon restart: the run's MCAP tells the whole story.

The daemon (executor + recorder, wired as the daemon wires them) flies a plan on
the in-process simulator (tests/inproc_link.py: real MAVLink messages, simulated
clock, no sockets — a fake of the link layer only), is stopped mid-mission as
SIGTERM stops it (nothing sent to the boat, the MCAP file finished), and while no
daemon runs the boat finishes / is disarmed / reboots. A new daemon re-attaches;
the run's files (read back with the mcap reader) must hold ``start`` and what
happened meanwhile, and no event may have been dropped.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from executor_config import executor_config
from executor_plans import demo_reach_plan
from inproc_link import InProcLink, make_sim

from onboard.cli.demo import DEMO_MAP, write_config
from onboard.common.config import load_config
from onboard.daemon.mission_service import MissionService
from onboard.daemon.recording import Recording
from onboard.executor import ExecState, MissionExecutor
from onboard.recorder.catalog import describe, iter_topic

pytestmark = pytest.mark.timeout(120)


class Daemon:
    """The daemon's mission half in-process: executor + recording on one link."""

    def __init__(self, rig: InProcLink, work: Path) -> None:
        cfg_path = work / "riverine.toml"
        if not cfg_path.exists():
            write_config(cfg_path, vehicle_url="tcpout://127.0.0.1:5760", depth="/dev/null",
                         sidescan="/dev/zero", data_dir=work / "data", socket_path=work / "c.sock")
        self.cfg = load_config(cfg_path)
        self.recording = Recording(self.cfg)
        self.ex = MissionExecutor(
            rig, executor_config(work / "data" / "executor", base=self.cfg),
            clock=rig.now)
        self.ex.events.add_callback(
            lambda ev: self.recording.on_exec_event(ev, self.ex.plan.text if self.ex.plan else None))
        self.rig = rig
        self._telemetry: asyncio.Task[None] | None = None

    async def start(self) -> None:
        await self.recording.start()
        self._telemetry = asyncio.get_running_loop().create_task(
            self.recording.follow_link(self.rig), name="telemetry")  # type: ignore[arg-type]
        self.ex.start_supervision()

    async def stop(self) -> None:
        """What SIGTERM does: nothing to the boat, progress persisted, the file finished."""
        assert self._telemetry is not None
        self._telemetry.cancel()
        await asyncio.wait([self._telemetry])
        await self.ex.close()
        self.recording.close()


def run_events(logs: Path, run_id: str) -> list[dict[str, Any]]:
    files = sorted(logs.glob("*.mcap"))
    assert files and all(describe(f).complete for f in files), files
    # In the order they happened (receipt time on the one monotonic clock), whatever the
    # files' names: a restarted daemon may stamp its file by another clock source.
    evs = [m for f in files for _t, m in iter_topic(f, "/mission/events") if m.get("run_id") == run_id]
    return sorted(evs, key=lambda m: m["t_mono_ns"])


async def _scenario(tmp_path: Path, meanwhile: Callable[[InProcLink], Awaitable[None]],
                    settled: Callable[[MissionExecutor], bool],
                    then: Callable[[Daemon], Awaitable[None]] | None = None,
                    ) -> tuple[list[str], Daemon, str]:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    async with rig.running():
        await rig.until(lambda: rig.gps.latest is not None and rig.gps.latest.has_3d_fix
                        and rig.home.latest is not None, 120, "a 3D fix and home")
        d1 = Daemon(rig, tmp_path)
        await d1.start()
        await d1.ex.load(plan)
        await d1.ex.start()
        run_id = d1.ex.record.run_id if d1.ex.record else ""
        await rig.until(lambda: d1.ex.record is not None and d1.ex.record.reached_index >= 1, 600,
                        "item 1 reached")
        await d1.stop()

        await meanwhile(rig)  # no daemon runs

        d2 = Daemon(rig, tmp_path)
        await d2.start()
        assert await d2.ex.attach()
        await rig.until(lambda: settled(d2.ex), 120, "the executor to settle")
        if then is not None:
            await then(d2)
        await d2.stop()
    kinds = [m["kind"] for m in run_events(d2.cfg.logs_dir, run_id)]
    return kinds, d2, run_id


async def test_mission_completed_while_no_daemon_ran_is_logged_complete(tmp_path: Path) -> None:
    async def finish(rig: InProcLink) -> None:
        await rig.until(lambda: rig.sim.vehicle.mission_state == "complete", 1800, "the mission to end")

    kinds, d2, _ = await _scenario(tmp_path, finish, lambda ex: ex.state == ExecState.COMPLETE)
    assert kinds[0] == "load" and "start" in kinds, kinds
    assert kinds.index("reattached") < kinds.index("complete"), kinds
    assert d2.recording.recorder.events_dropped == 0
    assert d2.recording.status()["events_pending"] == 0, "every event is in a file"


async def test_disarm_while_no_daemon_ran_is_logged_interrupted(tmp_path: Path) -> None:
    async def disarm(rig: InProcLink) -> None:
        rig.disarm_by_operator()
        await rig.until(lambda: rig.heartbeat.latest is not None and not rig.heartbeat.latest.armed,
                        10, "a disarmed heartbeat")

    kinds, d2, _ = await _scenario(tmp_path, disarm, lambda ex: ex.state == ExecState.INTERRUPTED)
    assert "start" in kinds and "interrupted" in kinds, kinds
    assert kinds.index("reattached") < kinds.index("interrupted")
    assert d2.ex.status().resume_index is not None, "resume knows where to re-seat"
    assert d2.recording.recorder.events_dropped == 0


async def test_reboot_while_no_daemon_ran_is_logged_interrupted(tmp_path: Path) -> None:
    async def reboot(rig: InProcLink) -> None:
        rig.inject("reboot")
        await rig.until(lambda: rig.reboots == 1 and rig.heartbeat.latest is not None
                        and rig.heartbeat.latest.mode == "MANUAL", 30, "the reboot")

    kinds, d2, _ = await _scenario(tmp_path, reboot, lambda ex: ex.state == ExecState.INTERRUPTED)
    assert "start" in kinds and "interrupted" in kinds, kinds
    assert d2.recording.recorder.events_dropped == 0


async def test_repeated_status_texts_are_one_event_and_a_count(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    text = "Field Elevation Set: 0m"
    async with rig.running():
        await rig.until(lambda: rig.home.latest is not None, 120, "home")
        d = Daemon(rig, tmp_path)
        await d.start()
        await d.ex.load(plan)
        await d.ex.start()
        for _ in range(37):  # as ArduPilot after boot: many a second
            rig.sim.vehicle.statustext(6, text)
            await rig.until(lambda: True, 0, "")
            rig.step(0.02)
        t0 = rig.now()
        await rig.until(lambda: rig.now() > t0 + 11, 30, "the window to pass")
        rig.sim.vehicle.statustext(6, "PreArm: something else")
        await rig.until(lambda: any("something else" in e.message for e in d.ex.events.history),
                        10, "the next text")
        await d.stop()
    logged = [m["detail"] for f in d.cfg.logs_dir.glob("*.mcap")
              for _t, m in iter_topic(f, "/mission/events") if m["kind"] == "statustext"]
    mine = [t for t in logged if t.startswith(text)]
    assert mine == [text, f"{text} (x36)"], logged


async def test_killed_mid_upload_a_new_daemon_uploads_again_and_the_load_reaches_a_log(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    caplog.set_level("INFO")
    async with rig.running():
        await rig.until(lambda: rig.home.latest is not None, 120, "home")
        d1 = Daemon(rig, tmp_path)
        await d1.start()
        loading = asyncio.get_running_loop().create_task(d1.ex.load(plan))
        await rig.until(lambda: len(rig.gcs.received("MISSION_REQUEST")) >= 3, 30, "the upload under way")
        loading.cancel()
        await asyncio.wait([loading])
        await d1.stop()
        assert any("event not in any MCAP file: load" in r.getMessage() for r in caplog.records), \
            "a load that never became a run still reaches the daemon's log"

        d2 = Daemon(rig, tmp_path)
        await d2.start()
        assert await d2.ex.attach()
        assert d2.ex.state == ExecState.LOADED, "half an upload is not a mission on the vehicle"
        await d2.ex.upload()
        await d2.ex.start()
        run_id = d2.ex.record.run_id if d2.ex.record else ""
        await rig.until(lambda: d2.ex.state == ExecState.COMPLETE, 1800, "completion")
        await d2.stop()
    kinds = [m["kind"] for m in run_events(d2.cfg.logs_dir, run_id)]
    assert kinds.index("start") < kinds.index("complete"), kinds
    assert {"reattached", "uploaded", "verified", "start", "complete"} <= set(kinds), kinds
    assert d2.recording.recorder.events_dropped == 0


async def test_a_dead_follower_task_is_a_health_failure_not_a_log_line(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    async with rig.running():
        await rig.until(lambda: rig.home.latest is not None, 120, "home")
        d = Daemon(rig, tmp_path)
        await d.start()
        await d.ex.load(plan)
        await d.ex.start()
        assert not d.ex.failed.is_set()
        rig.position.publish(None)  # type: ignore[arg-type]  # garbage the follower chokes on
        await asyncio.wait_for(d.ex.failed.wait(), 10)
        assert d.ex.failure is not None and "exec-position" in d.ex.failure
        await d.stop()


async def test_disarmed_during_a_link_loss_is_interrupted_when_the_link_returns(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(demo_reach_plan()))
    async with rig.running():
        await rig.until(lambda: rig.home.latest is not None, 120, "home")
        d = Daemon(rig, tmp_path)
        await d.start()
        await d.ex.load(plan)
        await d.ex.start()
        await rig.until(lambda: d.ex.record is not None and d.ex.record.reached_index >= 1, 600,
                        "item 1 reached")
        rig.inject("link_drop", 10.0)
        await rig.until(lambda: not rig.connected, 10, "the link to drop")
        assert d.ex.state == ExecState.RUNNING, "a link loss alone changes nothing"
        service = MissionService(d.cfg)
        service.link = rig  # type: ignore[assignment]
        v = service.vehicle_status()
        assert v["connected"] is False and v["mode"] is None and v["armed"] is None, \
            "a dead link's last heartbeat is not reported as the vehicle's state"
        assert v["last_seen"]["mode"] == "AUTO"
        assert (d.ex.status().mode, d.ex.status().armed) == ("UNKNOWN", None)
        rig.disarm_by_operator()  # unseen: the link is down
        await rig.until(lambda: rig.connected, 30, "the link to return")
        await rig.until(lambda: d.ex.state != ExecState.RUNNING, 30, "the executor to judge")
        assert d.ex.state == ExecState.INTERRUPTED
        run_id = d.ex.record.run_id if d.ex.record else ""
        await d.stop()
    kinds = [m["kind"] for m in run_events(d.cfg.logs_dir, run_id)]
    assert kinds.index("link_lost") < kinds.index("link_regained") < kinds.index("interrupted"), kinds


async def test_after_a_reboot_while_no_daemon_ran_resume_reseats_and_completes_in_the_same_run(
        tmp_path: Path) -> None:
    async def reboot(rig: InProcLink) -> None:
        rig.inject("reboot")
        await rig.until(lambda: rig.reboots == 1 and rig.heartbeat.latest is not None
                        and rig.heartbeat.latest.mode == "MANUAL"
                        and rig.gps.latest is not None and rig.gps.latest.has_3d_fix, 60,
                        "the autopilot back with a fix")

    async def resume(d: Daemon) -> None:
        before = d.ex.status().resume_index
        rp = await d.ex.resume()
        assert rp is not None and rp.index == before, "re-seated where the record said"
        await d.rig.until(lambda: d.ex.state == ExecState.COMPLETE, 1800, "completion")

    kinds, d2, _ = await _scenario(tmp_path, reboot, lambda ex: ex.state == ExecState.INTERRUPTED,
                                   resume)
    order = [k for k in kinds if k in ("start", "reattached", "interrupted", "reseated", "resume",
                                        "complete")]
    assert order == ["start", "reattached", "interrupted", "reseated", "resume", "complete"], kinds
    assert d2.rig.uploads == 1, "the mission survived the reboot: no re-upload"
    assert d2.recording.recorder.events_dropped == 0
