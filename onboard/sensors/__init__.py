"""Sensor kinds, one module each, and their registry (:mod:`onboard.sensors.registry`).

See docs/architecture.md, "How to add a sensor".
"""
