"""Issue 28, item 8: one default mission capacity (planner, simulator, executor, docs),
and a deterministic refusal from the autopilot is not retried — transient failures,
and the NO_SPACE of an autopilot still booting ("Only 0 items are supported"), are.

The refusal tests run the executor over real MAVSDK against the simulator process
(real sockets). Fail on main: the simulator held 700 items (a 724-item default leg
was refused), and a NO_SPACE upload was tried five times over ~12 s.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from executor_config import executor_config
from executor_plans import make_plan_doc
from pymavlink.dialects.v20 import ardupilotmega as M
from support.inproc import InProcessSim

from missions.plans.planfile import DEFAULT_CAPACITY
from onboard.cli.demo import DEMO_MAP
from onboard.common.config import ExecutorSection
from onboard.executor import MissionExecutor
from onboard.executor.errors import UploadFailed
from onboard.sim.launcher import SimProcess
from onboard.sim.runner import SimConfig
from onboard.vehicle.link import LinkConfig, VehicleLink

REPO = Path(__file__).resolve().parents[1]


def _planner_default_capacity() -> int:
    from missions import cli as planner_cli

    parser = argparse.ArgumentParser()
    planner_cli.register(parser.add_subparsers(dest="command"))
    action = next(a for sub in parser._subparsers._group_actions  # type: ignore[union-attr]
                  for name, p in sub.choices.items() if name == "plan"  # type: ignore[union-attr]
                  for a in p._actions if a.dest == "capacity")
    return int(action.default)


def test_one_default_capacity_for_planner_simulator_executor_and_docs() -> None:
    from onboard.sim import vehicle as sim_vehicle

    assert sim_vehicle.MAX_MISSION_ITEMS == DEFAULT_CAPACITY
    assert ExecutorSection().max_mission_items == DEFAULT_CAPACITY
    assert _planner_default_capacity() == DEFAULT_CAPACITY
    for doc in ("docs/simulator.md", "docs/executor.md"):
        text = (REPO / doc).read_text()
        assert "default 700" not in text and "more than 700 items" not in text, doc


def test_the_simulator_takes_a_full_default_leg(tmp_path: Path) -> None:
    """A default plan's leg is DEFAULT_CAPACITY items with home: the simulator asks for them."""
    sim = InProcessSim(SimConfig(map_path=DEMO_MAP, listen=[], depth_link=str(tmp_path / "d"),
                                 sidescan_link=str(tmp_path / "s"), gps_noise_m=0.0))
    try:
        gcs = sim.gcs()
        sim.run_until(11.0)  # past the boot's storage delay
        gcs.mark()
        gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, DEFAULT_CAPACITY, 0))
        m = gcs.wait_for("MISSION_REQUEST", 1.0)
        assert m.seq == 0
        gcs.mark()
        gcs.send_to_vehicle(M.MAVLink_mission_count_message(1, 1, DEFAULT_CAPACITY + 1, 0))
        assert gcs.wait_for("MISSION_ACK", 1.0).type == M.MAV_MISSION_NO_SPACE
    finally:
        sim.close()


def _plan(tmp_path: Path) -> tuple[Path, int]:
    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    doc: dict[str, Any] = make_plan_doc(length_m=160, width_m=36, spacing_m=5, margin_m=10,
                                        vertex_step_m=40, lon0=(lon_a + lon_b) / 2,
                                        lat0=(lat_a + lat_b) / 2, origin_xy=(-80, -18))
    path = tmp_path / "reach.plan"
    path.write_text(json.dumps(doc))
    return path, len(doc["mission"]["items"])


def _retries(caplog: pytest.LogCaptureFixture) -> int:
    return sum("failed (attempt" in r.getMessage() for r in caplog.records)


@asynccontextmanager
async def _sim_link(tmp_path: Path, speedup: float, sim_args: list[str],
                    **link: Any) -> AsyncIterator[VehicleLink]:
    """The simulator process and a real MAVSDK link to it."""
    async with SimProcess.astart(DEMO_MAP, speedup=speedup, workdir=tmp_path / "sim",
                                 extra_args=sim_args) as sim:
        cfg = LinkConfig(url=sim.mavsdk_url, heartbeat_timeout_s=30.0, rates_hz={}, **link)
        async with VehicleLink(cfg) as vehicle_link:
            (tmp_path / "data").mkdir()
            yield vehicle_link


@pytest.mark.slow
@pytest.mark.timeout(120)
async def test_no_space_is_not_retried_and_says_what_to_set(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    plan, n = _plan(tmp_path)
    assert n > 10
    # An autopilot holding home + 9 items; the executor told it holds 1000 (a wrong
    # executor.max_mission_items): the upload is refused with NO_SPACE, every time.
    async with _sim_link(tmp_path, 5.0, ["--mission-capacity", "10"]) as link:
        await link.wait_ready(60.0)  # past the boot: its NO_SPACE is not this one
        ex_cfg = executor_config(tmp_path / "data", max_mission_items=1000)
        async with MissionExecutor(link, ex_cfg) as ex:
            with pytest.raises(UploadFailed) as info:
                await ex.load(plan)
    message = str(info.value)
    assert "refused by the autopilot: TOO_MANY_MISSION_ITEMS (not retried)" in message, message
    assert "executor.max_mission_items" in message
    assert _retries(caplog) == 0, [r.getMessage() for r in caplog.records if "attempt" in r.getMessage()]


@pytest.mark.slow
@pytest.mark.timeout(150)
async def test_the_no_space_of_a_booting_autopilot_is_retried_until_it_takes_the_plan(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    plan, n = _plan(tmp_path)
    # Storage up only 12 s after boot, and a link that waits just 0.5 s for it: the link
    # gives up ("still starting"), the executor must retry (its five tries span ~13 s),
    # and the upload goes through.
    async with _sim_link(tmp_path, 1.0, ["--storage-delay", "12"], boot_upload_wait_s=0.5) as link:
        async with MissionExecutor(link, executor_config(tmp_path / "data")) as ex:
            loaded = await ex.load(plan)
    assert len(loaded.items) == n
    assert link.storage_not_ready_mono_ns is not None, "the boot refusal was seen"
