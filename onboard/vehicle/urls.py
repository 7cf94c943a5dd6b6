"""The autopilot connection URLs the vehicle link opens: one list, for the link and the config check,
and one reading of them (:func:`parse_endpoint`) for the simulator and the test launchers.

Stdlib only and tiny, so ``riverine config check`` can use it without loading the link.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import urlsplit

# MAVSDK's connection URL schemes (mavsdk 4) that the link is known to open.
URL_SCHEMES = ("serial://", "udpin://", "udpout://", "tcpin://", "tcpout://", "udp://", "tcp://")
#: The old spellings, as MAVSDK reads them: ``udp://`` listens, ``tcp://`` connects.
SCHEME_ALIASES = {"udp": "udpin", "tcp": "tcpout"}
_PYMAVLINK = {"tcpout": "tcp:", "tcpin": "tcpin:", "udpin": "udpin:", "udpout": "udpout:"}


@dataclass(frozen=True, slots=True)
class MavlinkUrl:
    """One end of a MAVLink connection, as a URL names it."""

    kind: str
    """serial, tcpin, tcpout, udpin or udpout (aliases resolved)."""
    host: str
    """The host (for ``*in`` by default every address); for serial, the device path."""
    port: int
    """The port (0: a free one); for serial, the baud rate."""

    @property
    def pymavlink(self) -> str:
        """The same endpoint as pymavlink spells it (``tcpout://H:P`` is ``tcp:H:P``)."""
        if self.kind == "serial":
            return f"{self.host},{self.port}"
        return f"{_PYMAVLINK[self.kind]}{self.host}:{self.port}"


def parse_endpoint(url: str) -> MavlinkUrl:
    """Read a MAVSDK-style URL; ValueError says what is wrong with it."""
    if url.startswith("serial://"):
        path, _, baud = url[len("serial://"):].rpartition(":")
        if not path.startswith("/") or not baud.isdigit():
            raise ValueError("expected serial:///ABSOLUTE/PATH:BAUD with a standard baud rate")
        return MavlinkUrl("serial", path, int(baud))
    parts = urlsplit(url)
    kind = SCHEME_ALIASES.get(parts.scheme, parts.scheme)
    if kind not in _PYMAVLINK:
        raise ValueError("scheme must be tcpin, tcpout, udpin, udpout or serial")
    host = parts.hostname or ("0.0.0.0" if kind.endswith("in") else "127.0.0.1")
    try:
        port = parts.port
    except ValueError as err:
        raise ValueError("bad port") from err
    if port is None:
        raise ValueError("a port is required (0 picks a free one)")
    return MavlinkUrl(kind, host, port)


def url_problem(url: str) -> str | None:
    """Why the link cannot open ``url``, or ``None`` if it can."""
    if url.startswith(URL_SCHEMES) and url.split("://", 1)[1]:
        return None
    return f"expected a MAVSDK connection URL starting with one of {', '.join(URL_SCHEMES)}"
