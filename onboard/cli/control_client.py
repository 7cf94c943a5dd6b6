"""The control socket's client, in a crew's command (``riverine status``, ``mission``,
``demo``): blocking, standard library only, so that it starts fast over SSH. The
line format and limits are in :mod:`onboard.common.control_protocol`.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from drivers.shared.backoff import Backoff
from onboard.common import control_protocol as protocol
from onboard.common.control_protocol import (
    BAD_INPUT,
    RETRY,
    SOCKET_ENV,
    encode_request,
    socket_path,
)
from onboard.common.errors import CommandError, ControlError


def add_socket_option(p: argparse.ArgumentParser) -> None:
    """``--socket PATH`` for a command that talks to the daemon."""
    p.add_argument("--socket", metavar="PATH",
                   help=f"control socket (default ${SOCKET_ENV}, else /run/riverine/control.sock)")


def socket_of(args: argparse.Namespace) -> str:
    """The socket a command given ``add_socket_option`` talks to."""
    return socket_path(str(args.socket) if args.socket else None, os.environ)


class ControlClient:
    """Blocking client for the CLI (fast to start over SSH: stdlib only)."""

    def __init__(self, path: str | Path, timeout_s: float = 10.0) -> None:
        self.path = str(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""
        self._next_id = 1
        self._last_used = 0.0

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._buf = b""

    def _connect(self) -> socket.socket:
        if self._sock is not None:
            # The daemon closes a connection idle for protocol.IDLE_TIMEOUT_S: do not race it.
            if time.monotonic() - self._last_used < protocol.IDLE_TIMEOUT_S / 2:
                return self._sock
            self.close()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout_s)
        try:
            _connect_retrying(sock, self.path, self.timeout_s)
        except FileNotFoundError as err:
            sock.close()
            raise ControlError(f"control socket {self.path} does not exist: is the daemon "
                               "running? (systemctl status riverine)") from err
        except PermissionError as err:
            sock.close()
            raise ControlError(f"control socket {self.path}: permission denied; the user "
                               "must be in the daemon's group (see docs/daemon.md)") from err
        except ConnectionRefusedError as err:
            sock.close()
            raise ControlError(f"control socket {self.path}: connection refused: the daemon "
                               "is not running") from err
        except OSError as err:
            sock.close()
            raise ControlError(f"control socket {self.path}: {err}") from err
        self._sock = sock
        return sock

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one command; the result, or raise ControlError/CommandError.

        A reply saying the request was not acted on for want of room (``retry``: a crowd
        of connections) is not the answer: the request goes again on a new connection,
        after a short pause, until ``timeout_s`` has passed since the first try.
        """
        deadline = time.monotonic() + self.timeout_s
        backoff = Backoff(0.05, 1.0)
        while True:
            obj = self._exchange(cmd, args)
            pause = backoff.take()
            if obj.get("ok") or obj.get(RETRY) is not True or time.monotonic() + pause > deadline:
                break
            self.close()
            time.sleep(pause)
        if not obj.get("ok"):
            msg = str(obj.get("error", "unknown error"))
            if obj.get("code") == BAD_INPUT:
                raise CommandError(msg)
            raise ControlError(msg)
        result = obj.get("result", {})
        return result if isinstance(result, dict) else {"value": result}

    def _exchange(self, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        """One request and its reply line, as an object."""
        sock = self._connect()
        rid = self._next_id
        self._next_id += 1
        payload = encode_request(rid, cmd, args)
        try:
            broken = False
            try:
                sock.sendall(payload)
            except (BrokenPipeError, ConnectionResetError):
                # The daemon stopped reading (and said why, if it could): read its reason.
                broken = True
            reply = self._read_line(sock)
            if broken:
                self.close()
        except TimeoutError as err:
            self.close()
            raise ControlError(f"no reply to {cmd} from {self.path} after "
                               f"{self.timeout_s:g} s") from err
        except OSError as err:
            self.close()
            raise ControlError(f"control socket {self.path}: {cmd}: {err}") from err
        finally:
            self._last_used = time.monotonic()
        try:
            obj = json.loads(reply)
        except ValueError as err:
            self.close()
            raise ControlError(f"control socket {self.path}: {cmd}: the reply is not JSON: "
                               f"{err}") from err
        if not isinstance(obj, dict):
            raise ControlError(f"control socket {self.path}: {cmd}: the reply is not an object")
        return obj

    def _read_line(self, sock: socket.socket) -> bytes:
        while b"\n" not in self._buf:
            chunk = sock.recv(65536)
            if not chunk:
                self.close()
                raise ControlError(f"control socket {self.path}: the daemon closed the "
                                   "connection")
            self._buf += chunk
            if len(self._buf) > protocol.MAX_LINE_BYTES:
                raise ControlError(f"control socket {self.path}: reply too long")
        line, _, self._buf = self._buf.partition(b"\n")
        return line


def _connect_retrying(sock: socket.socket, path: str, timeout_s: float) -> None:
    """Connect; a full listen queue (EAGAIN on a Unix socket) is waited out, not an error."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            sock.connect(path)
            return
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
