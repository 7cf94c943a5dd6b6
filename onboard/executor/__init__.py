"""The mission executor: fly a plan file on the vehicle link, safely, and resume it.

Public API (see docs/executor.md)::

    from onboard.common.config import Config  # [executor], [data] and [mission]
    from onboard.executor import MissionExecutor
    from onboard.vehicle.link import LinkConfig, VehicleLink
"""

from onboard.executor.errors import (
    CommandRefused,
    ConfigError,
    ExecutorError,
    PlanRejected,
    PreflightFailed,
    UploadFailed,
)
from onboard.executor.events import EventBus, EventKind, MissionEvent
from onboard.executor.executor import ExecutorStatus, MissionExecutor
from onboard.executor.machine import ExecState
from onboard.executor.plan import Plan, load_plan, parse_plan  # Plan: missions.plans.planfile's
from onboard.executor.progress import Progress, ResumePoint

__all__ = [
    "CommandRefused",
    "ConfigError",
    "EventBus",
    "EventKind",
    "ExecState",
    "ExecutorError",
    "ExecutorStatus",
    "MissionEvent",
    "MissionExecutor",
    "Plan",
    "PlanRejected",
    "PreflightFailed",
    "Progress",
    "ResumePoint",
    "UploadFailed",
    "load_plan",
    "parse_plan",
]
