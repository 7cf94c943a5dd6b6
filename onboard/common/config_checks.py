"""The checks of the daemon's configuration keys (``onboard/common/config.py``):
each key's ``field(metadata=meta(doc, check))``; a check returns None or what was
expected. A sensor kind's own keys (``onboard/sensors``) use them too.
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
from collections.abc import Callable
from typing import Any

from onboard.vehicle.urls import url_problem

# pyserial's serial_for_url handlers plus plain device paths.
_SERIAL_SCHEMES = ("socket://", "loop://", "rfc2217://", "spy://", "alt://", "hwgrep://")
# The rates Linux's termios (and so pyserial, and MAVSDK's serial:// URLs) can set.
_BAUDS = (50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600, 19200, 38400,
          57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1152000, 1500000,
          2000000, 2500000, 3000000, 3500000, 4000000)
#: AF_UNIX's sun_path is 108 bytes on Linux, its terminating NUL included.
UNIX_PATH_MAX_BYTES = 107

Check = Callable[[Any], str | None]


def meta(doc: str, check: Check | None = None) -> dict[str, Any]:
    return {"doc": doc, "check": check}


def in_range(lo: float, hi: float) -> Check:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"expected a number from {lo:g} to {hi:g}"
    return check


def at_least(lo: float) -> Check:
    def check(v: Any) -> str | None:
        return None if v >= lo else f"expected a number >= {lo:g}"
    return check


def serial_url(v: str) -> str | None:
    if v.startswith("/") or v.startswith(_SERIAL_SCHEMES):
        return None
    return f"expected a device path (/dev/ttyUSB0) or a pyserial URL ({', '.join(_SERIAL_SCHEMES)})"


def absolute(v: str) -> str | None:
    return None if v.startswith("/") else "expected an absolute path"


def baud_rate(v: int) -> str | None:
    return None if v in _BAUDS else f"expected a standard baud rate ({', '.join(map(str, _BAUDS))})"


def socket_path(v: str) -> str | None:
    if not v.startswith("/"):
        return "expected an absolute path"
    if "\0" in v:
        return "a path cannot hold a NUL character"
    n = len(os.fsencode(v))
    if n > UNIX_PATH_MAX_BYTES:
        return (f"{n} bytes long; an AF_UNIX socket path holds at most {UNIX_PATH_MAX_BYTES}"
                " bytes on Linux (sun_path): choose a shorter path")
    return None


def bind_address(v: str) -> str | None:
    if v == "localhost":
        return None
    try:
        ipaddress.ip_address(v)
    except ValueError:
        return "expected an IP address (127.0.0.1, 0.0.0.0, ::1, ::) or localhost"
    return None


def uids(v: tuple[int, ...]) -> str | None:
    bad = [u for u in v if not 0 <= u <= 2**32 - 2]
    return f"expected uids from 0 to {2**32 - 2}, got {bad}" if bad else None


def vehicle_url(v: str) -> str | None:
    """MAVSDK's URL forms, with the port and baud rate it would refuse at start."""
    problem = url_problem(v)
    if problem is not None:
        return problem
    scheme, rest = v.split("://", 1)
    if "\0" in v or any(c.isspace() for c in v):
        return "a connection URL cannot hold spaces or NUL characters"
    if scheme == "serial":
        path, sep, baud = rest.rpartition(":")
        if not sep:
            path, baud = rest, ""
        if not path.startswith("/"):
            return "expected serial:///dev/DEVICE:BAUD (an absolute device path)"
        if baud and not (baud.isdigit() and int(baud) in _BAUDS):
            return f"baud rate {baud!r}: expected one of {', '.join(map(str, _BAUDS))}"
        return None
    host, sep, port = rest.rpartition(":")
    if not sep or (not host and scheme in ("udpout", "tcpout", "tcp")):
        return f"expected {scheme}://HOST:PORT"
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        return f"port {port!r}: expected 1-65535"
    return None


def boat_id_check(v: str) -> str | None:
    return None if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", v) else (
        "expected 1-64 letters, digits, '.', '_' or '-' (it goes into file names)")


# --- [geometry]: the boat's sensor geometry and correction settings (issue 21) -------------
#: The longest lever arm accepted on any axis: a survey boat is a few metres long.
MAX_LEVER_ARM_M = 10.0


def lever_arm(v: tuple[float, float, float]) -> str | None:
    for axis, x in zip(("forward", "starboard", "down"), v, strict=True):
        if not (math.isfinite(x) and abs(x) <= MAX_LEVER_ARM_M):
            return (f"expected [forward, starboard, down] metres, each within "
                    f"±{MAX_LEVER_ARM_M:g} m; {axis} {x:g} m is not a lever arm on a survey boat")
    return None


def optional(check: Check) -> Check:
    return lambda v: None if v is None else check(v)


