"""A slow disk never makes the executor fall behind the autopilot, nor its record go back.

Each MISSION_ITEM_REACHED changes the mission record, which is saved with fsync
(executor/state.py). On a Pi's SD card, busy with the recorder's own writes, an fsync
takes tens of milliseconds. If the item follower waited for each save, a fast run of
items (short segments on a bend, a sped-up simulator) would pile up in its queue,
and past the queue's length (256) items would be lost: no ``item_reached``, no
``line_finished`` in the log. The follower hands the record to one writer, which
saves the newest one, one save at a time.

On the in-process rig (tests/inproc_link.py), the mission is started on the
simulated autopilot, then its clock is stopped and the test publishes the
autopilot's MISSION_ITEM_REACHED itself, 500 a second. The store's save is slowed
to 10 ms (a stand-in for an SD card's fsync: this machine's disk syncs in under a
millisecond, and a slow disk cannot be made here).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from pathlib import Path

import pytest
from executor_config import executor_config
from executor_plans import make_plan_doc
from inproc_link import InProcLink, make_sim
from test_executor_sim import wait_for

from onboard.cli.demo import DEMO_MAP
from onboard.executor import ExecState, MissionExecutor
from onboard.executor.state import MissionRecord
from onboard.vehicle import telemetry as tm

pytestmark = pytest.mark.timeout(60)
SLOW_SAVE_S = 0.010


def many_items_plan(path: Path) -> Path:
    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    doc = make_plan_doc(length_m=160, width_m=36, spacing_m=16 / 3, margin_m=10, vertex_step_m=1.0,
                        lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2, origin_xy=(-80, -18))
    path.write_text(json.dumps(doc))
    return path


async def test_a_burst_of_items_on_a_slow_disk_loses_none_and_saves_in_order(tmp_path: Path) -> None:
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    rig = InProcLink(make_sim(DEMO_MAP, tuple(props["start_lonlat"])))
    cfg = executor_config(tmp_path / "data" / "executor")
    async with MissionExecutor(rig, cfg, clock=rig.now) as ex:
        async with rig.running():
            await rig.until(lambda: rig.gps.latest is not None and rig.gps.latest.has_3d_fix
                            and rig.home.latest is not None, 120, "a 3D fix and home")
            plan = await ex.load(many_items_plan(tmp_path / "reach.plan"))
            n = len(plan.items)
            assert n > 500
            # The clock runs as fast as the CPU allows: on a loaded machine the boat flew 146 items
            # before the executor had seen its mission running (one CI run), which left too few
            # for the burst. So the boat creeps (the simulator's WP_SPEED; the executor does not
            # set it), and items it reaches before the burst are counted from the start.
            rig.sim.sim.vehicle.params.set("WP_SPEED", 0.1)
            reached: list[int] = []
            ex.events.add_callback(lambda e: reached.append(e.data["index"]) if e.kind.value == "item_reached" else None)
            await ex.start()
            await rig.until(lambda: ex.state == ExecState.RUNNING, 60, "running")
        # The autopilot's clock stands still; from here the test is the autopilot.
        burst = n - 1 - len(reached)
        assert burst > 400, f"only {burst} items left for the burst: it must overflow the follower's queue (256)"

        saved: list[int] = []
        real_save = ex.store.save

        def slow_save(record: MissionRecord) -> bool:
            time.sleep(SLOW_SAVE_S)
            saved.append(record.reached_index)
            return real_save(record)

        ex.store.save = slow_save  # type: ignore[method-assign]
        for seq in range(2, n + 1):  # plan item k is mission item k + 1 (0 is home)
            rig.item_reached.publish(tm.ItemReached(time.monotonic_ns(), seq))
            await asyncio.sleep(0.002)
        with contextlib.suppress(AssertionError):  # the assertions below say what is missing
            await wait_for(lambda: ex.state == ExecState.COMPLETE, 30, "completion")

        assert rig.item_reached.dropped == 0, f"{rig.item_reached.dropped} items fell off the follower's queue"
        assert reached == list(range(1, n)), f"{len(reached)} of {n - 1} items reported"
        assert ex.state == ExecState.COMPLETE
        assert ex.record is not None and ex.record.reached_index == n - 1
        assert saved == sorted(saved), "a save landed out of order"
        assert len(saved) < n / 4, f"{len(saved)} saves for {n} items: not coalesced"
    on_disk = ex.store.load()
    assert on_disk is not None and on_disk.reached_index == n - 1, "the newest record is on disk"
