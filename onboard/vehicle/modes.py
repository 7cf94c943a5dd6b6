"""ArduPilot Rover custom modes (HEARTBEAT.custom_mode) and their names."""

from __future__ import annotations

from enum import IntEnum


class RoverMode(IntEnum):
    MANUAL = 0
    ACRO = 1
    STEERING = 3
    HOLD = 4
    LOITER = 5
    FOLLOW = 6
    SIMPLE = 7
    DOCK = 8
    CIRCLE = 9
    AUTO = 10
    RTL = 11
    SMART_RTL = 12
    GUIDED = 15
    INITIALISING = 16


def mode_name(custom_mode: int | None) -> str:
    if custom_mode is None:
        return "UNKNOWN"
    try:
        return RoverMode(custom_mode).name
    except ValueError:
        return f"MODE_{custom_mode}"


def parse_mode(name: str) -> RoverMode:
    """``"loiter"`` / ``"LOITER"`` -> RoverMode.LOITER; ValueError names the choices."""
    try:
        return RoverMode[name.strip().upper()]
    except KeyError:
        choices = ", ".join(m.name.lower() for m in RoverMode)
        raise ValueError(f"unknown Rover mode {name!r}; expected one of {choices}") from None
