"""What the control socket's server (the daemon) and its client (a crew's command) agree on.

JSON lines: one request per line, one reply per line::

    -> {"id": 1, "cmd": "status"}
    <- {"id": 1, "ok": true, "result": {...}}
    <- {"id": 2, "ok": false, "error": "no mission loaded", "code": 2}

``code`` is the exit code the command should end with: ``BAD_INPUT`` (2) for a request
the daemon refuses as given, ``FAILED`` (1) for a failure at run time. ``"retry": true``
on an error says the request was not acted on and may be sent again as it is (the
daemon was out of room for connections); the client does so until its deadline. Standard library
only: the CLI imports this at start-up.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from onboard.common.config import ControlConfig

# Where a crew's command looks for the socket when no --socket is given; else the
# daemon's default (control.socket).
SOCKET_ENV = "RIVERINE_CONTROL_SOCKET"

# A plan of a long reach is a few hundred kB of JSON; 16 MiB bounds a line either way.
MAX_LINE_BYTES = 16 * 1024 * 1024
# A client must start a request within this of connecting or of its last reply (the
# daemon closes the connection after it) ...
IDLE_TIMEOUT_S = 5.0
# ... and have sent the whole line within this after its first byte (16 MiB over a
# Unix socket takes well under a second, even on a Pi).
REQUEST_TIMEOUT_S = 30.0

READ_ONLY_COMMANDS = frozenset({"status", "logs", "ping"})
COMMANDS = frozenset({"status", "logs", "ping", "mission.load", "mission.start",
                      "mission.pause", "mission.resume", "mission.abort"})

BAD_INPUT = 2
FAILED = 1
# A reply's key, true when the daemon did not act on the request and it may be sent
# again as it is: the connection was closed or refused for room, not for what it asked.
RETRY = "retry"


def socket_path(explicit: str | None, environ: Mapping[str, str]) -> str:
    """The socket a client talks to: ``explicit``, else ``$RIVERINE_CONTROL_SOCKET``,
    else the daemon's default."""
    if explicit:
        return explicit
    if environ.get(SOCKET_ENV):
        return environ[SOCKET_ENV]
    return ControlConfig().socket


def encode_request(rid: int, cmd: str, args: Mapping[str, Any]) -> bytes:
    """One request line."""
    return json.dumps({"id": rid, "cmd": cmd, **args}).encode() + b"\n"


def _finite(obj: Any) -> Any:
    """``obj`` with NaN and infinities replaced by None (JSON has no such numbers)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def encode_reply(obj: dict[str, Any]) -> bytes:
    """One reply line: always valid JSON (non-finite numbers become null)."""
    try:
        text = json.dumps(obj, separators=(",", ":"), default=str, allow_nan=False)
    except ValueError:
        text = json.dumps(_finite(obj), separators=(",", ":"), default=str, allow_nan=False)
    return text.encode() + b"\n"
