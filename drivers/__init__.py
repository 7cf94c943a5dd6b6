"""Riverine drivers: serial devices (NMEA 0183 depth sounder, side-scan status)."""
