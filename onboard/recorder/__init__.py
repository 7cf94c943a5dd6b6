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
from onboard.recorder.recorder import Recorder, RecorderSettings

__all__ = [
    "DepthReading", "GpsTime", "LogLine", "MissionEvent", "PlacementSettings",
    "PositionFix", "Recorder", "RecorderSettings", "SidescanStatus", "VehicleState",
]
