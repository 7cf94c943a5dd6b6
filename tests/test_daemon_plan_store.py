"""The daemon validates an uploaded plan before it stores anything (issue 16, point 5).

``MissionService.load`` with an executor that must never be reached: a rejected
plan raises before the executor sees it, and ``data/plans/`` stays empty. (The
executor is a stand-in here because validation happens before it is used; the
executor's own load is tested against the simulator in test_executor_sim.py.)
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from executor_plans import make_plan_doc

from onboard.config import load_config
from onboard.executor.errors import PlanRejected
from onboard.mission_service import MissionService

pytestmark = pytest.mark.timeout(60)


class _MustNotBeReached:
    async def load(self, path: Any) -> Any:
        raise AssertionError(f"the executor was given {path}")


def _service(tmp_path: Path) -> MissionService:
    cfg = load_config(None, environ={"RIVERINE_DATA_DIR": str(tmp_path / "data")}, use_default_path=False)
    svc = MissionService(cfg)
    svc.executor = _MustNotBeReached()  # type: ignore[assignment]
    return svc


def test_rejected_plans_leave_nothing_stored(tmp_path: Path) -> None:
    svc = _service(tmp_path)
    good = make_plan_doc()
    bad = [
        {**good, "fileType": "Mission"},
        {**good, "riverine": {**good["riverine"], "format_version": 99}},
        {**good, "mission": {**good["mission"], "items": []}},
    ]
    for k, doc in enumerate(bad * 9):  # 27 uploads, as a buggy script would
        with pytest.raises(PlanRejected):
            asyncio.run(svc.load(doc, f"bad{k}.plan"))
    stored = list(svc.plans_dir.glob("*")) if svc.plans_dir.exists() else []
    assert stored == [], f"rejected plans were stored: {stored[:3]}"
    assert sum(e.kind.value == "rejected" for e in svc.recent) >= 1, "the rejection is an event"
