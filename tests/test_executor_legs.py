"""A plan longer than the autopilot holds is flown leg after leg, as one mission.

On the in-process rig (tests/inproc_link.py: the simulator's autopilot model, real
MAVLink messages, simulated clock, no sockets — a fake of the link layer only), with
the simulator's mission capacity set as small as the executor's: a 20-item plan of
four survey lines on an autopilot that holds home + 6 items is four legs of one
line each. The daemon (executor + recorder, as in test_executor_reattach.py) must
fly every leg, upload each once, and log one run with every item and every line;
a daemon restart and an autopilot reboot during leg 2 must pick up on leg 2.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from executor_config import executor_config
from executor_plans import make_plan_doc
from inproc_link import InProcLink, make_sim
from test_executor_reattach import Daemon, run_events

from onboard.cli.demo import DEMO_MAP
from onboard.executor import ExecState

pytestmark = pytest.mark.timeout(150)
CAPACITY = 7  # home + 6 items: one 5-item line per leg


def four_line_plan() -> dict[str, Any]:
    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    return make_plan_doc(length_m=160, width_m=36, spacing_m=5, margin_m=10, vertex_step_m=40,
                         lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2, origin_xy=(-80, -18))


def legs_daemon(rig: InProcLink, work: Path) -> Daemon:
    d = Daemon(rig, work)
    d.ex.config = executor_config(work / "data" / "executor", base=d.cfg, max_mission_items=CAPACITY)
    return d


async def _fly_to_leg_2(tmp_path: Path, rig: InProcLink) -> tuple[Daemon, str]:
    plan = tmp_path / "reach.plan"
    plan.write_text(json.dumps(four_line_plan()))
    await rig.until(lambda: rig.gps.latest is not None and rig.gps.latest.has_3d_fix
                    and rig.home.latest is not None, 120, "a 3D fix and home")
    d = legs_daemon(rig, tmp_path)
    await d.start()
    p = await d.ex.load(plan)
    assert [(lg.first_item, lg.last_item) for lg in p.legs] == [(0, 4), (5, 9), (10, 14), (15, 19)]
    await d.ex.start()
    rec = d.ex.record
    assert rec is not None
    # On leg 2's survey line, past its second vertex.
    await rig.until(lambda: rec.leg == 1 and rec.reached_index >= 6, 1200, "item 6 of leg 2 reached")
    return d, rec.run_id


def _check_one_run(d: Daemon, run_id: str) -> list[dict[str, Any]]:
    evs = run_events(d.cfg.logs_dir, run_id)
    kinds = [m["kind"] for m in evs]
    assert kinds.count("start") == 1 and kinds.count("complete") == 1, kinds
    reached = {m["item"] for m in evs if m["kind"] == "item_reached"}
    assert reached == set(range(20)), sorted(reached)
    finished = {m["detail"] for m in evs if m["kind"] == "line_finished"}
    assert finished == {f"survey line {k} finished" for k in range(4)}, finished
    assert d.recording.recorder.events_dropped == 0
    return evs


async def test_four_legs_are_flown_one_after_the_other_as_one_run(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"]), mission_capacity=CAPACITY))
    async with rig.running():
        d, run_id = await _fly_to_leg_2(tmp_path, rig)
        await rig.until(lambda: d.ex.state == ExecState.COMPLETE, 2400, "completion")
        st = d.ex.status()
        await d.stop()
    assert st.items_reached == st.total_items == 20 and st.distance_left_m == 0
    assert rig.uploads == 4, "each leg uploaded once"
    evs = _check_one_run(d, run_id)
    started = [m["item"] for m in evs if m["kind"] == "leg" and " started at item " in m["detail"]]
    assert started == [5, 10, 15]


async def test_restart_then_reboot_during_leg_2_resume_on_leg_2_and_complete(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"]), mission_capacity=CAPACITY))
    async with rig.running():
        d1, run_id = await _fly_to_leg_2(tmp_path, rig)
        await d1.stop()
        await rig.until(lambda: True, 2, "a moment without a daemon")
        d2 = legs_daemon(rig, tmp_path)
        await d2.start()
        assert await d2.ex.attach()
        rec = d2.ex.record
        assert rec is not None and rec.leg == 1 and d2.ex.state == ExecState.RUNNING
        assert rec.current_index is not None and 6 <= rec.current_index <= 9, rec.current_index
        assert rig.uploads == 2, "re-attached to leg 2 without an upload"

        rig.inject("reboot")
        await rig.until(lambda: d2.ex.state == ExecState.INTERRUPTED, 120, "interrupted by the reboot")
        await rig.until(lambda: rig.heartbeat.latest is not None and rig.heartbeat.latest.mode == "MANUAL"
                        and rig.gps.latest is not None and rig.gps.latest.has_3d_fix, 60,
                        "the autopilot back with a fix")
        rp = await d2.ex.resume()
        assert rp is not None and 5 <= rp.index <= 9 and rp.line == 1, rp  # leg 2's line
        assert rig.uploads == 2, "leg 2 survived the reboot: no re-upload"
        await rig.until(lambda: d2.ex.state == ExecState.COMPLETE, 2400, "completion")
        await d2.stop()
    assert rig.uploads == 4
    _check_one_run(d2, run_id)
