"""The autopilot connection URLs the vehicle link opens: one list, for the link and the config check.

Stdlib only and tiny, so ``riverine config check`` can use it without loading the link.
"""

from __future__ import annotations

# MAVSDK's connection URL schemes (mavsdk 4) that the link is known to open.
URL_SCHEMES = ("serial://", "udpin://", "udpout://", "tcpin://", "tcpout://", "udp://", "tcp://")


def url_problem(url: str) -> str | None:
    """Why the link cannot open ``url``, or ``None`` if it can."""
    if url.startswith(URL_SCHEMES) and url.split("://", 1)[1]:
        return None
    return f"expected a MAVSDK connection URL starting with one of {', '.join(URL_SCHEMES)}"
