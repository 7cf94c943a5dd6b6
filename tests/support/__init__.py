"""Test support: launchers for the simulator and ArduPilot SITL, a faulty link relay, generated missions.

Tests and benchmarks only: no product module imports this package (tests/test_structure.py).
"""
