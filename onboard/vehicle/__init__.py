"""The vehicle link: one MAVSDK connection to the autopilot, typed telemetry streams."""
