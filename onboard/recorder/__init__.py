"""The MCAP recorder: synchronised GPS, depth, sonar, state and events (docs/recorder.md)."""

from onboard.recorder.inputs import (
    AttitudeSample,
    DepthReading,
    GnssRaw,
    GpsTime,
    LogLine,
    MissionEvent,
    PositionFix,
    SidescanStatus,
    TemperatureReading,
    VehicleState,
)
from onboard.recorder.placement import PlacementSettings
from onboard.recorder.recorder import Recorder, RecorderLogHandler, RecorderSettings

__all__ = [
    "AttitudeSample", "DepthReading", "GnssRaw", "GpsTime", "TemperatureReading", "LogLine", "MissionEvent", "PlacementSettings",
    "PositionFix", "Recorder", "RecorderLogHandler", "RecorderSettings", "SidescanStatus", "VehicleState",
]
