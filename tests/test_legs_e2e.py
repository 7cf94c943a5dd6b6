"""A 3,000-item plan through the real daemon on a 724-item autopilot (issue 14, part 3).

The simulator (a real process, ``--mission-capacity 724``: it refuses a bigger
upload with MAV_MISSION_NO_SPACE, as ArduPilot does) and the daemon (a real
process, driven by the CLI over its socket). The plan is ten survey lines of 300
items each in the bundled Neckar reach — vertices 0.47 m apart, so the 3,000
items make a short flight (~1.4 km; at 10x about 75 s of wall time, ~40
items reached a second: the executor's record writer keeps up, see
test_executor_record_writes.py). It is flown in five legs of two lines each; in the middle of leg 2
the operator pauses, the daemon is restarted (SIGTERM, a new process re-attaches)
and then the autopilot reboots (the operator resumes). The run's MCAP must hold one
run with every item reached and every line finished, and each leg uploaded exactly once.

The boat holds station while no daemon runs: flying on, it would finish a line
unheard (no ``line_finished``) or all of leg 2 if the restart is slow, and on a busy
machine it is (20 s seen). Re-attaching while the boat flies on is the rig's test
(test_executor_legs.py, simulated time: it cannot race) and the daemon's SIGTERM test
(test_daemon_mission_e2e.py).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from executor_plans import make_plan_doc
from test_daemon_mission_e2e import Daemon

from onboard.cli.demo import DEMO_MAP, write_config
from onboard.recorder.catalog import describe, iter_topic

harness = pytest.importorskip("onboard.sim.launcher")

SPEEDUP = 10.0  # ~40 items a second (at 6x, before the record writer coalesced saves)
N_LINES, PER_LINE = 10, 300


def long_plan() -> dict[str, Any]:
    feature = json.loads(DEMO_MAP.read_text())["features"][0]
    (lon_a, lat_a), (lon_b, lat_b) = feature["properties"]["start_lonlat"], feature["properties"]["end_lonlat"]
    doc = make_plan_doc(length_m=160, width_m=36, spacing_m=16 / 9, margin_m=10,
                        vertex_step_m=140 / (PER_LINE - 1) + 1e-9,
                        lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2, origin_xy=(-80, -18))
    assert len(doc["mission"]["items"]) == N_LINES * PER_LINE
    return doc


@pytest.fixture
def sim_and_config(tmp_path: Path) -> Iterator[tuple[Any, Path, Path]]:
    plan_path = tmp_path / "long.plan"
    plan_path.write_text(json.dumps(long_plan()))
    props = json.loads(DEMO_MAP.read_text())["features"][0]["properties"]
    sim = harness.SimProcess.start(DEMO_MAP, speedup=SPEEDUP, workdir=tmp_path / "sim",
                                   home=tuple(props["start_lonlat"]),
                                   extra_args=["--mission-capacity", "724"])
    cfg = tmp_path / "riverine.toml"
    write_config(cfg, vehicle_url=sim.mavsdk_url, depth=sim.depth_path,
                 sidescan=sim.sidescan_path, data_dir=tmp_path / "data",
                 socket_path=tmp_path / "control.sock")
    try:
        yield sim, cfg, plan_path
    finally:
        sim.stop()


def _mission(st: dict[str, Any]) -> dict[str, Any]:
    return dict(st["mission"])


@pytest.mark.timeout(600)
def test_3000_items_on_a_724_item_autopilot_with_a_restart_and_a_reboot_in_leg_2(
        sim_and_config: tuple[Any, Path, Path], tmp_path: Path) -> None:
    sim, cfg, plan_path = sim_and_config
    t0 = time.monotonic()
    d = Daemon(tmp_path, cfg)
    try:
        load = d.cli("mission", "load", str(plan_path))
        assert load.returncode == 0, load.stderr
        st = d.wait(lambda s: _mission(s)["state"] == "ready", 120, "upload of leg 1")
        assert _mission(st)["legs"] == N_LINES // 2 and _mission(st)["leg"] == 0
        assert sim.state()["mission_count"] == 2 * PER_LINE + 1, "leg 1 alone is on the autopilot"
        start = d.cli("mission", "start")
        assert start.returncode == 0, start.stderr
        mid_leg_2 = 2 * PER_LINE + PER_LINE // 2
        d.wait(lambda s: _mission(s)["leg"] == 1 and (_mission(s)["current_index"] or 0) >= mid_leg_2,
               240, "the middle of leg 2")
        pause = d.cli("mission", "pause")
        assert pause.returncode == 0, pause.stderr
        st = d.wait(lambda s: _mission(s)["state"] == "paused", 60, "the pause")
        run_id = _mission(st)["run_id"]
        stopped_at = _mission(st)["current_index"]
        assert 2 * PER_LINE <= stopped_at < 4 * PER_LINE
    finally:
        code = d.stop()
    assert code == 0

    d2 = Daemon(tmp_path, cfg)
    try:
        st = d2.wait(lambda s: _mission(s)["state"] == "paused", 60, "re-attach")
        assert _mission(st)["run_id"] == run_id and _mission(st)["leg"] == 1
        assert _mission(st)["current_index"] == stopped_at

        assert sim.control("reboot")["ok"]
        st = d2.wait(lambda s: _mission(s)["state"] == "interrupted", 60, "the reboot to interrupt")
        resume_at = _mission(st)["resume_index"]
        assert 2 * PER_LINE <= resume_at < 4 * PER_LINE, "resume re-seats on a line of leg 2"
        deadline = time.monotonic() + 90
        while True:  # the autopilot needs a fix again before it arms
            out = d2.cli("mission", "resume")
            if out.returncode == 0 or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        assert out.returncode == 0, out.stderr
        st = d2.wait(lambda s: _mission(s)["state"] == "complete", 300, "completion")
        assert _mission(st)["run_id"] == run_id
        assert st["recorder"]["events_dropped"] == 0
    finally:
        code = d2.stop()
    assert code == 0
    wall_s = time.monotonic() - t0

    files = sorted((tmp_path / "data" / "logs").glob("*.mcap"))
    assert files and all(describe(f).complete for f in files)
    evs = sorted((m for f in files for _t, m in iter_topic(f, "/mission/events") if m["run_id"] == run_id),
                 key=lambda m: m["t_mono_ns"])
    kinds = [m["kind"] for m in evs]
    assert kinds.count("start") == 1 and kinds.count("complete") == 1
    assert {"pause", "reattached", "interrupted", "reseated", "resume", "leg"} <= set(kinds), kinds
    reached = {m["item"] for m in evs if m["kind"] == "item_reached"}
    missing = set(range(N_LINES * PER_LINE)) - reached
    assert not missing, f"{len(missing)} items never reached: {sorted(missing)[:10]}..."
    finished = {m["detail"] for m in evs if m["kind"] == "line_finished"}
    assert finished == {f"survey line {k} finished" for k in range(N_LINES)}
    assert kinds.count("uploaded") == N_LINES // 2, "each leg uploaded once: none after the restart or reboot"
    legs_started = [m["item"] for m in evs if m["kind"] == "leg" and " started at item " in m["detail"]]
    assert legs_started == [2 * PER_LINE * k for k in range(1, N_LINES // 2)]
    print(f"\n3000 items, {N_LINES // 2} legs, {len(legs_started)} transitions, wall {wall_s:.0f} s")
