"""Uploaded plans are validated before anything is stored on the boat.

The real daemon against the simulator, plans sent with ``riverine mission load``:
a rejected plan leaves nothing under ``<data>/plans`` (25 rejected uploads used to
leave 25 files there — a way to fill the disk), a good one is stored once.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from executor_plans import demo_reach_plan
from test_daemon_mission_e2e import Daemon, start_sim_and_config


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    sim, cfg, _plan_path = start_sim_and_config(tmp_path)
    d = Daemon(tmp_path, cfg)
    try:
        d.wait(lambda s: s["mission"]["state"] != "no link", 30, "the vehicle link")
        yield d
    finally:
        d.stop()
        sim.stop()


def _bad_plans() -> list[tuple[str, dict[str, Any], str]]:
    good = demo_reach_plan()
    ashore = copy.deepcopy(good)
    ashore["mission"]["items"][3]["params"][4] += 0.01  # ~1.1 km north: on land
    version = copy.deepcopy(good)
    version["mission"]["version"] = 3
    items = copy.deepcopy(good)
    items["mission"]["items"] = "none"
    not_plan = {"fileType": "GeoJSON", "features": []}
    return [("ashore.plan", ashore, "ashore.plan"), ("version.plan", version, "version.plan"),
            ("items.plan", items, "items.plan"), ("other.plan", not_plan, "other.plan")]


@pytest.mark.timeout(120)
def test_rejected_plans_leave_nothing_stored_and_a_good_one_is_stored_once(
        daemon: Daemon, tmp_path: Path) -> None:
    plans_dir = tmp_path / "data" / "plans"
    for name, doc, named in _bad_plans():
        path = tmp_path / name
        path.write_text(json.dumps(doc))
        out = daemon.cli("mission", "load", str(path))
        assert out.returncode == 2, (name, out.stdout, out.stderr)
        assert named in out.stderr and "Traceback" not in out.stderr, out.stderr
        stored = sorted(p.name for p in plans_dir.glob("*")) if plans_dir.exists() else []
        assert stored == [], f"{name} was rejected but left {stored}"
    good = tmp_path / "reach.plan"
    good.write_text(json.dumps(demo_reach_plan()))
    out = daemon.cli("mission", "load", str(good))
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in plans_dir.iterdir()) == ["reach.plan"]
    assert json.loads((plans_dir / "reach.plan").read_text()) == demo_reach_plan()
