"""Riverine onboard: the daemon, vehicle link, mission executor, recorder and simulator."""

__version__ = "0.1.0"
