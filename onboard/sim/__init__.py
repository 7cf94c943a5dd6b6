"""A simulated survey boat: ArduPilot-Rover-like MAVLink vehicle, depth sounder, side-scan.

Run it with ``riverine sim``; drive it from tests with :mod:`onboard.sim.launcher`;
compare depth maps against :mod:`onboard.sim.bathymetry`. See ``docs/simulator.md``.
"""
