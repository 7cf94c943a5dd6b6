"""The one vocabulary of mission event kinds, shared by the executor, the daemon and
the recorder (``/mission/events``'s ``kind``). No mapping between them: an executor
event goes into the log under its own kind.

A run's boundaries are explicit on the events themselves (``MissionEvent.boundary``
in :mod:`onboard.executor.events`), not inferred here from kinds or states.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["EventKind", "MISSION_EVENT_KINDS"]


class EventKind(StrEnum):
    # -- the executor: a plan's life
    LOADED = "load"
    REJECTED = "rejected"
    UPLOADED = "uploaded"
    GEOFENCE_UPLOADED = "geofence_uploaded"
    VERIFIED = "verified"
    PREFLIGHT_FAILED = "preflight_failed"
    ARMED = "armed"
    STARTED = "start"
    CURRENT_ITEM = "current_item"
    ITEM_REACHED = "item_reached"
    LINE_STARTED = "line_started"
    LINE_FINISHED = "line_finished"
    PAUSED = "pause"
    RESUMED = "resume"
    ABORTED = "abort"
    COMPLETED = "complete"
    OVERRIDE = "override"
    INTERRUPTED = "interrupted"
    RESEATED = "reseated"
    LEG = "leg"  # a leg of a plan longer than the autopilot's capacity ended; the next goes up
    REATTACHED = "reattached"
    COMMAND_REFUSED = "command_refused"
    STATUSTEXT = "statustext"
    # -- links (the vehicle's from the executor, the sensors' from the daemon)
    LINK_LOST = "link_lost"
    LINK_REGAINED = "link_regained"
    SENSOR_LOST = "sensor_lost"
    SENSOR_REGAINED = "sensor_regained"
    # -- the recorder itself
    DISK_FULL = "disk_full"
    CLOCK = "clock"  # clock source change or step
    RECORDER = "recorder"  # file open / split / close
    OTHER = "other"


MISSION_EVENT_KINDS: tuple[str, ...] = tuple(k.value for k in EventKind)
