"""What ``drivers``, ``missions`` and ``onboard`` share (standard library only).

The one error root (``errors.RiverineError``), atomic file output (``fileio``), JSON
text from a user's file (``jsontext``), the one capped backoff (``backoff``) and the one
type check of a setting's value (``settings``). It lives in ``drivers/`` because that is
the lightest package (the daemon's path, no numpy or shapely); it imports nothing from
the three packages but itself.
"""
