"""Load a plan file and decide whether this boat may fly it.

The plan model, its reader and the "flyable here" checks are
``missions.plans.planfile`` (:class:`~missions.plans.planfile.Plan`,
:func:`~missions.plans.planfile.parse_plan`, :func:`~missions.plans.flyable.flyable_here`);
this module only runs both, before anything is sent to the vehicle, and turns
their error (file, field, value) into the executor's :class:`PlanRejected`
(exit code 2): a plan that fails here leaves the autopilot untouched.
"""

from __future__ import annotations

from pathlib import Path

from missions.errors import PlanFileError
from missions.plans.flyable import flyable_here
from missions.plans.planfile import DEFAULT_CAPACITY, Plan, read_plan
from missions.plans.planfile import parse_plan as read_plan_text
from onboard.executor.errors import PlanRejected

__all__ = ["Plan", "load_plan", "parse_plan"]


def load_plan(path: str | Path, *, max_items: int = DEFAULT_CAPACITY, water_tolerance_m: float = 0.5) -> Plan:
    """Read a plan file and check it may be flown here. Raises :class:`PlanRejected`.

    ``max_items`` is the most mission items the autopilot stores, home included;
    see :func:`missions.plans.flyable.flyable_here`.
    """
    try:
        return flyable_here(read_plan(path), max_items=max_items, water_tolerance_m=water_tolerance_m)
    except PlanFileError as err:
        raise PlanRejected(str(err)) from err


def parse_plan(text: str, *, source: str = "<plan>", max_items: int = DEFAULT_CAPACITY,
               water_tolerance_m: float = 0.5) -> Plan:
    """Check plan text; see :func:`load_plan`."""
    try:
        return flyable_here(read_plan_text(text, source), max_items=max_items,
                            water_tolerance_m=water_tolerance_m)
    except PlanFileError as err:
        raise PlanRejected(str(err)) from err
