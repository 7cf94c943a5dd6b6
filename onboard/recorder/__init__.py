"""The MCAP recorder: synchronised GPS, depth, sonar, state and events (docs/recorder.md)."""

from onboard.recorder.inputs import (
    DepthReading,
    GpsTime,
    LogLine,
    MissionEvent,
    PositionFix,
    SidescanStatus,
    VehicleState,
)
from onboard.recorder.placement import PlacementSettings
from onboard.recorder.recorder import Recorder, RecorderLogHandler, RecorderSettings

__all__ = [
    "DepthReading", "GpsTime", "LogLine", "MissionEvent", "PlacementSettings",
    "PositionFix", "Recorder", "RecorderLogHandler", "RecorderSettings", "SidescanStatus", "VehicleState",
]
