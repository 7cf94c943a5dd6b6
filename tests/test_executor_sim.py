"""Acceptance: the executor flies plans on the simulator (or a real SITL, see executor_backend)."""

from __future__ import annotations

import asyncio
import importlib.util
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest
from executor_backend import SITL_URL, vehicle

from onboard.executor import EventKind, ExecState, ExecutorConfig, MissionExecutor

pytestmark = pytest.mark.slow

if not SITL_URL and not os.environ.get("RIVERINE_SIM_PYTHONPATH") and importlib.util.find_spec("onboard.sim") is None:
    pytest.skip("the simulator (branch sim) is not merged yet", allow_module_level=True)


def write(tmp_path: Path, doc: dict[str, Any], name: str = "reach.plan") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def exec_config(tmp_path: Path, **kw: Any) -> ExecutorConfig:
    base: dict[str, Any] = {"data_dir": tmp_path / "data", "min_free_disk_mb": 1, "min_battery_pct": 20,
                            "mode_settle_s": 1.0, "persist_interval_s": 0.2}
    base.update(kw)
    (tmp_path / "data").mkdir(exist_ok=True)
    return ExecutorConfig(**base)


async def wait_state(ex: MissionExecutor, states: tuple[ExecState, ...], timeout_s: float) -> None:
    await wait_for(lambda: ex.state in states, timeout_s, f"state in {states}")


def kinds(ex: MissionExecutor) -> list[str]:
    return [e.kind.value for e in ex.events.history]


@pytest.mark.timeout(90)
async def test_full_mission_to_completion(tmp_path: Path) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc())
        async with MissionExecutor(link, exec_config(tmp_path)) as ex:
            plan = await ex.load(plan_path)
            assert v.proxy.sent["MISSION_COUNT"] == 1
            await ex.start()
            assert ex.state == ExecState.RUNNING
            await wait_state(ex, (ExecState.COMPLETE,), v.wall(plan.total_length_m / 2.0) + 30)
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
        async with MissionExecutor(link, exec_config(tmp_path, pause_mode="loiter")) as ex:
            await ex.load(plan_path)
            with pytest.raises(Exception, match="pause refused: the mission is not running"):
                await ex.pause()
            await ex.start()
            rec = ex.record
            assert rec is not None
            await wait_for(lambda: (rec.current_index or 0) >= 2, v.wall(120) + 10, "item 2")
            drifts: dict[str, float] = {}
            for mode in ("loiter", "hold"):
                ex.config = ExecutorConfig(**{**_cfg_dict(ex.config), "pause_mode": mode})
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
                assert await ex.resume() is None
                assert ex.state == ExecState.RUNNING
                mc = await link.mission_current.next(lambda m: True, 5, "MISSION_CURRENT")
                assert mc.seq == (idx or 0) + 1, "resume continues at the same item"
                await v.sleep_sim(15)
            # LOITER brakes (overshoot of a few metres at 4 m/s), comes back and stays put;
            # HOLD stops the motor and the boat goes downstream with the current.
            assert drifts["loiter"] < 3.0 and drifts["loiter_max"] < 10.0, drifts
            assert drifts["loiter_steady_spread"] < 1.0, drifts
            if v.is_sim:  # SITL's rover has no current to drift in
                assert drifts["hold"] > 15.0 and drifts["hold"] > 5 * drifts["loiter"], drifts
            assert "paused" in kinds(ex) and "resumed" in kinds(ex)
            await ex.abort()


def _cfg_dict(cfg: ExecutorConfig) -> dict[str, Any]:
    return {f: getattr(cfg, f) for f in cfg.__slots__}


@pytest.mark.timeout(90)
async def test_abort_returns_home_and_refuses_what_no_longer_applies(tmp_path: Path) -> None:
    async with vehicle(tmp_path) as v, v.link() as link:
        plan_path = write(tmp_path, v.plan_doc())
        async with MissionExecutor(link, exec_config(tmp_path, abort_mode="rtl")) as ex:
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
            await v.sleep_sim(20)
            d1 = _dist_m(*_pos(link), home.lat_deg, home.lon_deg)
            assert d1 < d0 - 20.0, (d0, d1)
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
