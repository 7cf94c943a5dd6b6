"""Acceptance: the executor flies plans on the simulator (or a real SITL, see executor_backend)."""

from __future__ import annotations

import asyncio
import functools
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from executor_backend import reap, vehicle
from executor_config import executor_config
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.common.config import Config
from onboard.executor import (
    EventKind,
    ExecState,
    MissionExecutor,
    PlanRejected,
    PreflightFailed,
)
from onboard.vehicle.errors import CommandRejected, VehicleError

pytestmark = [pytest.mark.slow, pytest.mark.sitl]


def write(tmp_path: Path, doc: dict[str, Any], name: str = "reach.plan") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def exec_config(tmp_path: Path, **kw: Any) -> Config:
    base: dict[str, Any] = {"min_battery_pct": 20, "mode_settle_s": 1.0, "persist_interval_s": 0.2,
                            # A busy two-core machine stalls a SITL for seconds at times.
                            "mode_command_timeout_s": 10.0}
    base.update(kw)
    (tmp_path / "data").mkdir(exist_ok=True)
    return executor_config(tmp_path / "data", **base)


async def wait_state(ex: MissionExecutor, states: tuple[ExecState, ...], timeout_s: float) -> None:
    await wait_for(lambda: ex.state in states, timeout_s, f"state in {states}")


async def wait_last_reached(ex: MissionExecutor, index: int) -> None:
    # MISSION_CURRENT may report "complete" just before the last MISSION_ITEM_REACHED.
    await wait_for(
        lambda: any(e.kind == EventKind.ITEM_REACHED and e.data["index"] == index for e in ex.events.history),
        5, f"item {index} reached")


def kinds(ex: MissionExecutor) -> list[str]:
    return [e.kind.value for e in ex.events.history]


@pytest.mark.timeout(90)
async def test_full_mission_to_completion(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc())
        async with MissionExecutor(link, exec_config(tmp_path)) as ex:
            plan = await ex.load(plan_path)
            assert v.proxy.sent["MISSION_COUNT"] == 1 + transfer_retries(caplog)
            await ex.start()
            assert ex.state == ExecState.RUNNING
            await wait_state(ex, (ExecState.COMPLETE,), v.wall(plan.total_length_m / 2.0) + 30)
            await wait_last_reached(ex, len(plan.items) - 1)
            st = ex.status()
            assert st.items_reached == st.total_items == len(plan.items)
            assert st.distance_left_m == 0.0
            reached = [e.data["index"] for e in ex.events.history if e.kind == EventKind.ITEM_REACHED]
            assert reached == list(range(len(plan.items)))
            # The boat ended at the last waypoint.
            truth = await v.truth()
            if truth is not None:
                last = plan.items[-1]
                d = _dist_m(truth["true_lat"], truth["true_lon"], last.lat, last.lon)
                assert d < 5.0


def transfer_retries(caplog: pytest.LogCaptureFixture) -> int:
    """Uploads the executor retried (each sends MISSION_COUNT again): a loaded SITL can
    answer an upload out of sequence (MAVSDK: INVALID_SEQUENCE) and the retry succeeds."""
    return sum("upload failed (attempt" in r.getMessage() for r in caplog.records)


def _dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dy = (lat2 - lat1) * 111_320.0
    dx = (lon2 - lon1) * 111_320.0 * math.cos(math.radians(lat1))
    return math.hypot(dx, dy)


async def wait_for(pred: Any, timeout_s: float, what: str) -> None:
    # Polling the executor's public state, as `riverine status` would (test helper).
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                if pred():
                    return
                await asyncio.sleep(0.05)
    except TimeoutError as err:
        raise AssertionError(f"timeout waiting for {what} after {timeout_s} s") from err


def _pos(link: Any) -> tuple[float, float]:
    p = link.position.latest
    assert p is not None
    return p.lat_deg, p.lon_deg


@pytest.mark.timeout(90)
async def test_pause_in_a_current_loiter_holds_hold_drifts_and_resume_continues(tmp_path: Path) -> None:
    async with vehicle(tmp_path, current_mps=0.5) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc(n_lines=2, length_m=200.0))
        async with MissionExecutor(link, exec_config(tmp_path, pause="loiter")) as ex:
            await ex.load(plan_path)
            with pytest.raises(Exception, match="pause refused: the mission is not running"):
                await ex.pause()
            await ex.start()
            rec = ex.record
            assert rec is not None
            await wait_for(lambda: (rec.current_index or 0) >= 2, v.wall(120) + 10, "item 2")
            drifts: dict[str, float] = {}
            for mode in ("loiter", "hold"):
                ex.config = replace(ex.config, mission=replace(ex.config.mission, pause=mode))
                idx = rec.current_index
                await ex.pause()
                assert ex.state == ExecState.PAUSED
                assert link.heartbeat.latest is not None and link.heartbeat.latest.mode == mode.upper()
                p0 = _pos(link)  # where the pause was asked for
                track = []
                for _ in range(60):
                    await v.sleep_sim(1)
                    track.append(_dist_m(*p0, *_pos(link)))
                drifts[mode] = track[-1]
                drifts[mode + "_max"] = max(track)
                drifts[mode + "_steady_spread"] = max(track[20:]) - min(track[20:])
                assert ex.state == ExecState.PAUSED  # our own mode change is not an override
                # The item the autopilot holds as current while paused (the boat may
                # have reached the one it was heading to while the pause went out).
                assert link.mission_current.latest is not None
                paused_seq = link.mission_current.latest.seq
                assert paused_seq in ((idx or 0) + 1, (idx or 0) + 2), "pause kept the mission where it was"
                reached: list[int] = []

                async def collect(out: list[int]) -> None:
                    async for r in link.item_reached.stream():
                        out.append(r.seq)

                collector = asyncio.create_task(collect(reached), name="collect-items-reached")
                await asyncio.sleep(0)  # subscribed before the resume goes out
                try:
                    assert await ex.resume() is None
                    assert ex.state == ExecState.RUNNING
                    # At 20x the boat may reach that item before we look at
                    # MISSION_CURRENT again, so judge by what it reaches next: the same
                    # item, not a later one and not a restart.
                    await wait_for(functools.partial(bool, reached), v.wall(120) + 10, "an item reached after resume")
                    assert reached[0] == paused_seq, f"resume continues at the same item: {reached}"
                    await v.sleep_sim(15)
                finally:
                    collector.cancel()
            # LOITER brakes (overshoot of a few metres at 4 m/s), comes back and holds
            # within a few metres: the real autopilot's boat, with SITL's 3 m/s wind and
            # waves, ended 2.7-8 m from its point (the simulator: ~2 m), so the crew's
            # claim is "within LOITER_RADIUS_M", on both backends.
            assert drifts["loiter"] < LOITER_RADIUS_M and drifts["loiter_max"] < 15.0, drifts
            assert drifts["loiter_steady_spread"] < 3.0, drifts
            # HOLD stops the motor: the boat goes with the current (the simulator's river)
            # or the wind (SITL has no current; it drifted ~17 m in 60 s in its wind).
            assert drifts["hold"] > 10.0 and drifts["hold"] > 1.5 * drifts["loiter"], drifts
            if v.is_sim:
                assert drifts["hold"] > 15.0 and drifts["hold"] > 5 * drifts["loiter"], drifts
            assert "pause" in kinds(ex) and "resume" in kinds(ex)
            await ex.abort()


#: How close LOITER keeps the boat to where it paused (measured on Rover SITL: 2.7-8 m).
LOITER_RADIUS_M = 10.0


@pytest.mark.timeout(90)
async def test_abort_returns_home_and_refuses_what_no_longer_applies(tmp_path: Path) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc())
        async with MissionExecutor(link, exec_config(tmp_path, abort="rtl")) as ex:
            with pytest.raises(Exception, match="start refused: no plan loaded"):
                await ex.start()
            await ex.load(plan_path)
            await ex.start()
            rec = ex.record
            assert rec is not None
            await wait_for(lambda: rec.reached_index >= 2, v.wall(120) + 10, "item 2 reached")
            await ex.abort()
            assert ex.state == ExecState.ABORTED
            assert link.heartbeat.latest is not None and link.heartbeat.latest.mode == "RTL"
            home = link.home.latest
            assert home is not None
            d0 = _dist_m(*_pos(link), home.lat_deg, home.lon_deg)
            # The boat turns round (it may have been heading away) and comes home: closer
            # by 20 m within 60 s of boat time (a fixed 20 s window missed it, 14 m closer,
            # when a busy machine delayed the positions).
            await wait_for(lambda: _dist_m(*_pos(link), home.lat_deg, home.lon_deg) < d0 - 20.0,
                           v.wall(60) + 10, f"RTL to bring the boat 20 m closer to home than {d0:.0f} m")
            for command in (ex.pause, ex.resume, ex.abort):
                with pytest.raises(Exception, match="refused"):
                    await command()
            assert ex.state == ExecState.ABORTED
            assert sum(1 for k in kinds(ex) if k == "command_refused") == 4


@pytest.mark.timeout(90)
async def test_operator_override_stands_down_until_explicit_resume(tmp_path: Path) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc())
        async with MissionExecutor(link, exec_config(tmp_path)) as ex:
            await ex.load(plan_path)
            await ex.start()
            rec = ex.record
            assert rec is not None
            await wait_for(lambda: rec.reached_index >= 1, v.wall(120) + 10, "item 1 reached")
            v.operator_set_mode(0)  # MANUAL, from the operator's GCS / RC
            await wait_for(lambda: ex.state == ExecState.OVERRIDDEN, 5, "override detected")
            assert "override" in kinds(ex)
            sent_before = v.proxy.sent["COMMAND_LONG"]
            await v.sleep_sim(30)
            # The daemon never fights the radio: no command went out, the boat stays in MANUAL.
            assert v.proxy.sent["COMMAND_LONG"] == sent_before
            assert link.heartbeat.latest is not None and link.heartbeat.latest.mode == "MANUAL"
            assert ex.state == ExecState.OVERRIDDEN
            rp = await ex.resume()
            assert ex.state == ExecState.RUNNING and rp is not None
            mc = await link.mission_current.next(lambda m: m.seq == rp.seq, 5, "the re-seated item")
            assert link.heartbeat.latest.mode == "AUTO" and mc.seq == rp.seq
            await ex.abort()


@pytest.mark.timeout(120)
async def test_autopilot_reboot_resumes_from_the_right_line_with_rewind(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc(n_lines=3, length_m=200.0, vertex_step_m=40.0))
        cfg = exec_config(tmp_path, resume_rewind_m=15.0)
        async with MissionExecutor(link, cfg) as ex:
            plan = await ex.load(plan_path)
            await ex.start()
            rec = ex.record
            assert rec is not None
            line = plan.lines[1]
            k0 = line.first_item + 3  # heading to the 3rd vertex of line 1
            await wait_for(lambda: (rec.current_index or 0) >= k0, v.wall(300) + 10, f"item {k0} current")
            await v.sleep_sim(4)  # ~16 m into the 40 m leg
            k, along = rec.current_index, rec.along_m
            assert k is not None and line.first_item + 3 <= k <= line.last_item, "still on line 1"
            assert plan.cum_m[k - 1] < along <= plan.cum_m[k]
            rate_requests = v.proxy.sent["COMMAND_LONG:511"]
            v.reboot()
            await wait_for(lambda: ex.state == ExecState.INTERRUPTED, 10, "the interruption")
            assert "interrupted" in kinds(ex)
            why = next(e.message for e in ex.events.history if e.kind == EventKind.INTERRUPTED)
            assert "autopilot rebooted" in why, why
            # ArduPilot forgot where it was: disarmed, mission back at the start.
            await link.heartbeat.next(lambda h: not h.armed, 5, "disarmed after reboot")
            await link.mission_current.next(lambda m: m.seq == 0, 10, "mission reset to 0")
            await link.gps.next(lambda g: g.has_3d_fix, v.wall(30) + 30, "a fix after reboot")
            await link.heartbeat.next(lambda h: h.mode != "INITIALISING", 10, "booted")
            # It forgot the message rates the link asked for: asked again.
            await wait_for(lambda: v.proxy.sent["COMMAND_LONG:511"] > rate_requests, 10, "rates asked again")
            try:
                rp = await ex.resume()
            except VehicleError:
                # A SITL the user started (RIVERINE_SITL_URL) with its DataFlash log on can undo
                # the first arm after a reboot at once ("Throttle armed", "Throttle disarmed", no
                # reason): its main loop waits for the log file to open and Rover's lockup check
                # disarms (see support.sitl.BOOT_PARAMS; the SITLs started here log nothing).
                # The executor refused the resume and disarmed, as designed, and stays interrupted
                # with its resume point; the crew starts it again. So does the test, once.
                if v.is_sim or v.sitl is not None:
                    raise
                assert ex.state == ExecState.INTERRUPTED
                rp = await ex.resume()
            assert rp is not None
            assert rp.line == line.id, "resumes on the line it was surveying"
            assert line.first_item <= rp.index < k
            # The boat went on a few metres between our snapshot and the reboot, so
            # the rewind is measured from where the executor saw it interrupted,
            # which is no earlier than our snapshot.
            assert along - 0.5 <= rp.along_m <= along + 30.0
            assert plan.cum_m[rp.index] <= rp.along_m - 15.0 or rp.index == line.first_item
            assert rp.rewind_m >= 15.0
            mc = await link.mission_current.next(lambda m: m.seq == rp.seq, 5, "re-seated item")
            assert mc.seq == rp.seq and link.heartbeat.latest is not None
            assert link.heartbeat.latest.armed and link.heartbeat.latest.mode == "AUTO"
            await wait_state(ex, (ExecState.COMPLETE,), v.wall(400) + 20)
            await wait_last_reached(ex, len(plan.items) - 1)
            hist = ex.events.history
            seat = max(i for i, e in enumerate(hist) if e.kind == EventKind.RESEATED)
            before = [e.data["index"] for e in hist[:seat] if e.kind == EventKind.ITEM_REACHED]
            after = [e.data["index"] for e in hist[seat:] if e.kind == EventKind.ITEM_REACHED]
            assert before[-1] == k - 1  # interrupted on the leg to item k
            # The re-flown part starts at the re-seated vertex, behind the interruption, and
            # goes on along the line to the end: overlap, no gap.
            assert after == list(range(rp.index, len(plan.items)))
            assert rp.index <= before[-1]
            # The mission survived the reboot in the autopilot's storage: never re-uploaded.
            assert v.proxy.sent["MISSION_COUNT"] == 1 + transfer_retries(caplog)


@pytest.mark.timeout(120)
async def test_executor_sigkill_and_restart_continues_the_same_mission_without_reupload(
    tmp_path: Path, riverine_backend: str,
) -> None:
    # 10x, so that the mission outlasts a restart of the executor on a loaded machine.
    async with vehicle(tmp_path, speedup=10.0) as v:
        plan_path = write(tmp_path, v.plan_doc(n_lines=3, length_m=200.0))
        data = tmp_path / "data"
        stderr_log = tmp_path / "executor.stderr"
        link_json = json.dumps({k: getattr(v.link_config(), k) for k in (
            "connect_timeout_s", "heartbeat_timeout_s", "command_timeout_s", "rates_hz")})
        exec_json = json.dumps({"min_battery_pct": 20, "persist_interval_s": 0.2, "mode_settle_s": 1.0})

        async def spawn(*extra: str) -> asyncio.subprocess.Process:
            return await asyncio.create_subprocess_exec(
                sys.executable, "-m", "onboard.executor", "--url", v.url, "--data-dir", str(data),
                "--link", link_json, "--executor", exec_json, "--set", "data.min_free_mb=1", *extra,
                stdout=asyncio.subprocess.PIPE, stderr=stderr_log.open("ab"),
            )

        async def events_until(proc: asyncio.subprocess.Process, done: Any, timeout_s: float) -> list[dict[str, Any]]:
            seen: list[dict[str, Any]] = []
            assert proc.stdout is not None
            async with asyncio.timeout(timeout_s):
                while True:
                    line = await proc.stdout.readline()
                    if not line and done is None:
                        return seen
                    assert line, (
                        f"executor exited early; events: {[e['kind'] for e in seen]}; "
                        f"stderr: {stderr_log.read_text()[-2000:]}"
                    )
                    ev = json.loads(line)
                    seen.append(ev)
                    if ev["kind"] == "load":
                        v.set_param("WP_SPEED", v.wp_speed_mps)
                    if done is not None and done(ev):
                        return seen

        first = await spawn("--plan", str(plan_path))
        try:
            ev1 = await events_until(
                first, lambda e: e["kind"] == "item_reached" and e["data"]["index"] >= 2, v.wall(200) + 20)
        finally:
            await reap(first)  # SIGKILL: no clean-up, no goodbye
        assert [e["kind"] for e in ev1].count("uploaded") == 1
        assert v.proxy.sent["MISSION_COUNT"] == 1
        run_id = next(e["run_id"] for e in ev1 if e["kind"] == "start")
        commands_before = v.proxy.sent["COMMAND_LONG:176"], v.proxy.sent["COMMAND_LONG:224"]

        second = await spawn()  # no plan: it must find the run it left
        try:
            ev2 = await events_until(second, None, v.wall(400) + 30)  # until it exits
            rc = await asyncio.wait_for(second.wait(), 10)
            assert rc == 0, f"the restarted executor exited {rc}: {stderr_log.read_text()[-2000:]}"
        finally:
            await reap(second)
        assert "complete" in [e["kind"] for e in ev2]
        reattached = next(e for e in ev2 if e["kind"] == "reattached")
        assert reattached["data"]["state"] == "running" and reattached["run_id"] == run_id
        assert reattached["data"]["index"] >= 3, "continues where the boat is, not from the start"
        assert reattached["data"]["index"] < len(json.loads(plan_path.read_text())["mission"]["items"]) - 1
        assert "uploaded" not in [e["kind"] for e in ev2] and "start" not in [e["kind"] for e in ev2]
        # Nothing re-uploaded, no mode or current-item command: the mission just went on.
        assert v.proxy.sent["MISSION_COUNT"] == 1
        assert (v.proxy.sent["COMMAND_LONG:176"], v.proxy.sent["COMMAND_LONG:224"]) == commands_before
        reached = [e["data"]["index"] for e in ev2 if e["kind"] == "item_reached"]
        assert reached and reached[-1] == len(json.loads(plan_path.read_text())["mission"]["items"]) - 1


@pytest.mark.timeout(120)
async def test_ten_second_link_drop_mission_completes(tmp_path: Path) -> None:
    async with vehicle(tmp_path, speedup=5.0) as v, v.link(reconnect_after_s=1.0) as link:
        # Ten seconds of boat time, but never shorter in wall time than the link needs
        # to notice (1 s without heartbeats) and to reconnect (1 s more), with room for
        # a busy machine: at 5x a 2 s cut raced the reconnect and sometimes won.
        cut_wall_s = max(v.wall(10.0), 6.0)
        # The boat must still be on the mission when the link is back: lines long enough
        # for the cut and 10 s (wall) more at the backend's speed (a SITL the user runs
        # at 10x covers 240 m during a 6 s cut).
        line_m = max(80.0, (cut_wall_s + 10.0) * v.speedup * v.wp_speed_mps / 2)
        plan_path = write(tmp_path, v.plan_doc(n_lines=2, length_m=line_m, vertex_step_m=40.0))
        async with MissionExecutor(link, exec_config(tmp_path)) as ex:
            plan = await ex.load(plan_path)
            await ex.start()
            rec = ex.record
            assert rec is not None
            await wait_for(lambda: rec.reached_index >= 1, v.wall(60) + 10, "item 1 reached")
            v.proxy.cut(cut_wall_s)
            await wait_for(lambda: not link.connected, 10.0, "the link loss to be noticed")
            assert ex.state == ExecState.RUNNING  # the autopilot carries on; so does the executor
            await wait_for(lambda: link.connected, v.wall(10) + 15, "the link to come back")
            await wait_state(ex, (ExecState.COMPLETE,), v.wall(plan.total_length_m / 2.0) + 30)
            k = kinds(ex)
            assert k.index("link_lost") < k.index("link_regained") < k.index("complete")
            assert "override" not in k and "interrupted" not in k
            assert ex.status().distance_left_m == 0.0
            # The link dropped its connection and made a new one (reconnect_after_s = 1 s).
            assert v.proxy.connections >= 2


BAD_PLANS: list[tuple[str, Any]] = [
    ("not JSON", lambda d: "{ this is not json"),
    ("wrong file type", lambda d: {**d, "fileType": "Mission"}),
    ("unknown format version", lambda d: {**d, "riverine": {**d["riverine"], "format_version": 2}}),
    ("waypoint outside the geofence", lambda d: _moved(d, 2, 0.02, 0.0)),
    ("roles do not match items", lambda d: {**d, "riverine": {**d["riverine"], "items": d["riverine"]["items"][:-1]}}),
]


def _moved(doc: dict[str, Any], k: int, dlat: float, dlon: float) -> dict[str, Any]:
    d = json.loads(json.dumps(doc))
    d["mission"]["items"][k]["params"][4] += dlat
    d["mission"]["items"][k]["params"][5] += dlon
    return d


@pytest.mark.timeout(60)
async def test_every_kind_of_bad_plan_is_rejected_with_nothing_sent(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        async with MissionExecutor(link, exec_config(tmp_path)) as ex:
            good = v.plan_doc()
            for name, mutate in BAD_PLANS:
                doc = mutate(good)
                p = tmp_path / f"{name.replace(' ', '_')}.plan"
                p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
                with pytest.raises(PlanRejected) as info:
                    await ex.load(p)
                assert str(p) in str(info.value), name
            await v.sleep_sim(5)
            uploads = {k: n for k, n in v.proxy.sent.items() if k.startswith("MISSION_")}
            assert uploads == {}, uploads
            assert ex.state == ExecState.IDLE
            assert kinds(ex).count("rejected") == len(BAD_PLANS)
            truth = await v.truth()
            if truth is not None:
                assert truth["mission_count"] == 1  # home only
            # The sniffer does see an upload when there is one.
            await ex.load(write(tmp_path, good, "good.plan"))
            assert v.proxy.sent["MISSION_COUNT"] == 1 + transfer_retries(caplog)


@pytest.mark.timeout(60)
async def test_preflight_refuses_then_operator_arms(tmp_path: Path) -> None:
    problems = ["sounder: no sentence for 12 s"]
    async with vehicle(tmp_path) as v, v.link() as link:
        cfg = exec_config(tmp_path, arming="operator", min_free_mb=10**12)
        async with MissionExecutor(link, cfg, sensors_check=lambda: list(problems)) as ex:
            await ex.load(write(tmp_path, v.plan_doc()))
            with pytest.raises(PreflightFailed) as info:
                await ex.start()
            msg = str(info.value)
            assert "sensors: sounder: no sentence for 12 s" in msg, msg
            assert "disk: " in msg and "< required 1000000000000 MB" in msg, msg
            assert v.proxy.sent["COMMAND_LONG:400"] == 0 and ex.state == ExecState.READY
            problems.clear()
            ex.config = replace(ex.config, data=replace(ex.config.data, min_free_mb=1))
            starting = asyncio.create_task(ex.start())
            await v.sleep_sim(10)
            # The daemon does not arm: it waits for the operator.
            assert not starting.done() and v.proxy.sent["COMMAND_LONG:400"] == 0
            assert link.heartbeat.latest is not None and not link.heartbeat.latest.armed
            v.operator_command(400, 1)  # the operator arms
            if v.is_sim:
                await asyncio.wait_for(starting, 10)
            else:
                try:
                    await asyncio.wait_for(asyncio.shield(starting), v.wall(30) + 10)
                except TimeoutError:
                    # A SITL the user started, with its DataFlash log on, can undo an arm at
                    # once (see support.sitl.BOOT_PARAMS; ours log nothing). The daemon
                    # must simply go on waiting; the operator arms again.
                    if v.sitl is not None:
                        raise
                    assert not starting.done() and v.proxy.sent["COMMAND_LONG:400"] == 0
                    v.operator_command(400, 1)
                    await asyncio.wait_for(starting, v.wall(30) + 10)
            assert ex.state == ExecState.RUNNING and link.heartbeat.latest.mode == "AUTO"
            status = ex.status().to_dict()
            json.dumps(status)
            assert status["state"] == "running" and status["total_items"] > 0
            assert status["eta_s"] is not None and status["eta_s"] > 0
            await ex.abort()


@pytest.mark.timeout(60)
async def test_link_regained_pause_policy_and_gcs_heartbeats(tmp_path: Path) -> None:
    async with vehicle(tmp_path, speedup=10.0) as v, v.link(gcs_heartbeats=True, system_id=246) as link:
        async with MissionExecutor(link, exec_config(tmp_path, on_link_regained="pause")) as ex:
            await ex.load(write(tmp_path, v.plan_doc()))
            await ex.start()
            hb0 = v.proxy.sent["HEARTBEAT"]
            await asyncio.sleep(2.5)
            # 1 Hz GCS heartbeats (wall time), so the autopilot's GCS failsafe can work.
            assert 2 <= v.proxy.sent["HEARTBEAT"] - hb0 <= 4
            v.cut_link(v.speedup * 2.0)  # 2 s of wall time
            await wait_for(lambda: not link.connected, 5, "link loss")
            await wait_for(lambda: ex.state == ExecState.PAUSED, 15, "paused after the link came back")
            k = kinds(ex)
            assert k.index("link_lost") < k.index("link_regained") < k.index("pause")
            assert link.heartbeat.latest is not None and link.heartbeat.latest.mode == "LOITER"
            await ex.abort()


@pytest.mark.timeout(60)
async def test_link_publishes_the_autopilots_gps_time_for_the_recorders_clock(tmp_path: Path) -> None:
    # An unsynchronised Pi logs by the autopilot's GPS time (SYSTEM_TIME): the link
    # must deliver it, with the boot time that ties it to the position fixes.
    async with vehicle(tmp_path) as v, v.link() as link:
        st = await link.system_time.next(lambda s: s.time_unix_usec > 0, v.wall(20) + 10, "SYSTEM_TIME with GPS time")
        assert st.time_unix_usec > 1_577_836_800_000_000  # after 2020-01-01: a real UTC, not a boot count
        assert st.time_boot_ms > 0
        later = await link.system_time.next(lambda s: s.time_boot_ms > st.time_boot_ms, v.wall(20) + 10, "a later SYSTEM_TIME")
        assert later.time_unix_usec > st.time_unix_usec


@pytest.mark.timeout(120)
async def test_a_refused_start_never_leaves_the_boat_armed(tmp_path: Path) -> None:
    # On the real autopilot (issue 11) a start whose AUTO was refused left the boat armed
    # in HOLD. Both orders of failure, each made to happen at its exact step by the
    # operator's GCS acting as the daemon's command goes out.
    async with vehicle(tmp_path) as v, v.link() as link:
        # A short readiness wait: the second start is refused for want of readiness.
        async with MissionExecutor(link, exec_config(tmp_path, ready_wait_s=3.0)) as ex:
            await ex.load(write(tmp_path, v.plan_doc()))

            def on_hold(msg: Any) -> None:  # arming refused: BATT_ARM_VOLT raised just before
                if msg.get_type() == "COMMAND_LONG" and msg.command == 176 and int(msg.param2) == 4:
                    v.set_param("BATT_ARM_VOLT", 99.0)
                    v.proxy.on_sent = None

            v.proxy.on_sent = on_hold
            with pytest.raises(CommandRejected, match="refused arm"):
                await ex.start()
            await v.sleep_sim(3)
            assert link.heartbeat.latest is not None and not link.heartbeat.latest.armed
            assert ex.state == ExecState.READY
            # The autopilot's next SYS_STATUS carries its failing pre-arm check (at 20x on a
            # loaded machine that can take longer than 3 s of its time to arrive).
            if link.readiness().ready:
                await link.health.next(lambda h: h.prearm_ok is False, v.wall(30) + 10,
                                       "SYS_STATUS with the failing pre-arm check")
            # Asked again, the pre-start check says why, in the autopilot's words; nothing is armed.
            arms = v.proxy.sent["COMMAND_LONG:400"]
            with pytest.raises(PreflightFailed, match="autopilot not ready: .*Battery 1 below minimum arming voltage"):
                await ex.start()
            assert v.proxy.sent["COMMAND_LONG:400"] == arms
            assert "Battery 1 below minimum arming voltage" in link.readiness().reason

            v.set_param("BATT_ARM_VOLT", 0.0)
            r = await link.wait_ready(v.wall(30) + 10)
            assert r.ready, r.reason

            def on_current(msg: Any) -> None:  # armed, then the mission is gone: AUTO refused
                if msg.get_type() == "COMMAND_LONG" and msg.command == 224:
                    op = v._operator()
                    v.proxy.inject(mavlink.MAVLink_mission_clear_all_message(1, 1, 0).pack(op))
                    v.proxy.on_sent = None

            v.proxy.on_sent = on_current
            with pytest.raises(VehicleError, match="refused set current item"):
                await ex.start()
            # The daemon armed the boat, so it disarmed it again before reporting the refusal.
            await link.heartbeat.next(lambda h: not h.armed, 5, "disarmed after the refused start")
            await v.sleep_sim(5)
            assert not link.heartbeat.latest.armed and ex.state == ExecState.READY
            assert v.proxy.sent["COMMAND_LONG:400"] == arms + 2  # armed once, disarmed once
            assert any("disarmed again" in e.message for e in ex.events.history)
