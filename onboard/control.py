"""The control socket: JSON lines over a Unix socket (and, if configured, TCP).

One request per line, one reply per line::

    -> {"id": 1, "cmd": "status"}
    <- {"id": 1, "ok": true, "result": {...}}
    <- {"id": 2, "ok": false, "error": "no mission loaded", "code": 2}

Commands: ``status``, ``logs``, ``mission.load`` (``plan``: the plan file's JSON,
``name``: its file name — the client reads the file, so the daemon, which runs
with ``ProtectHome``, never needs to read a user's home), ``mission.start``,
``mission.pause``, ``mission.resume``, ``mission.abort``.

Access: the socket is mode 0660 and owned by the service's group, so the file
system already keeps others out; on top of that every connection's SO_PEERCRED
(pid, uid, gid) is logged and checked against root, the daemon's own user, the
configured ``allowed_uids`` and members of the group. A refused client gets one
error line and the connection is closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import json
import logging
import os
import pwd
import socket
import struct
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.config import ControlConfig
from onboard.errors import CommandError, ControlError

log = logging.getLogger(__name__)

# A plan of a long reach is a few hundred kB of JSON; 16 MiB bounds a client's line.
MAX_LINE_BYTES = 16 * 1024 * 1024
MAX_CLIENTS = 16
READ_ONLY_COMMANDS = frozenset({"status", "logs", "ping"})
COMMANDS = frozenset({"status", "logs", "ping", "mission.load", "mission.start",
                      "mission.pause", "mission.resume", "mission.abort"})


@dataclass(frozen=True, slots=True)
class Peer:
    """Who is on the other end of a connection."""

    pid: int | None
    uid: int | None
    gid: int | None
    transport: str  # "unix" or "tcp"
    address: str = ""

    def describe(self) -> str:
        if self.transport == "tcp":
            return f"tcp {self.address}"
        user = _user_name(self.uid)
        return f"pid {self.pid} uid {self.uid}({user}) gid {self.gid}"


Handler = Callable[[str, dict[str, Any], Peer], Awaitable[dict[str, Any]]]


def _user_name(uid: int | None) -> str:
    if uid is None:
        return "?"
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of a connected AF_UNIX peer (Linux SO_PEERCRED)."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", raw)
    return pid, uid, gid


def resolve_group(name: str) -> int | None:
    """The gid of ``name``; the daemon's own group when empty; None if unknown."""
    if not name:
        return os.getegid()
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        return None


class AccessPolicy:
    """Who may use the Unix socket."""

    def __init__(self, group_gid: int | None, allowed_uids: tuple[int, ...] = ()) -> None:
        self.group_gid = group_gid
        self.allowed_uids = frozenset(allowed_uids)
        self.own_uid = os.geteuid()

    def allows(self, uid: int, gid: int) -> tuple[bool, str]:
        if uid == 0:
            return True, "root"
        if uid == self.own_uid:
            return True, "the daemon's user"
        if uid in self.allowed_uids:
            return True, "allowed_uids"
        if self.group_gid is not None:
            if gid == self.group_gid:
                return True, "primary group"
            try:
                entry = pwd.getpwuid(uid)
                if self.group_gid in os.getgrouplist(entry.pw_name, entry.pw_gid):
                    return True, "group member"
            except KeyError:
                pass
        return False, "not root, not the daemon's user, not in allowed_uids nor the group"


class ControlServer:
    """Serves the control protocol; owns the listening sockets."""

    def __init__(self, cfg: ControlConfig, handler: Handler) -> None:
        self.cfg = cfg
        self.handler = handler
        self.path = Path(cfg.socket)
        self.group_gid = resolve_group(cfg.group)
        self.policy = AccessPolicy(self.group_gid, cfg.allowed_uids)
        self._servers: list[asyncio.AbstractServer] = []
        self._clients: set[asyncio.Task[None]] = set()
        self.tcp_port: int | None = None
        self.refused = 0

    async def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._remove_stale()
        old_umask = os.umask(0o117)  # created 0660: no window where others may connect
        try:
            server = await asyncio.start_unix_server(self._on_client, path=str(self.path),
                                                     limit=MAX_LINE_BYTES)
        finally:
            os.umask(old_umask)
        self._servers.append(server)
        os.chmod(self.path, 0o660)
        if self.group_gid is None:
            log.warning("control group %r does not exist: the socket keeps the daemon's "
                        "group %d", self.cfg.group, os.getegid())
        elif self.group_gid != os.getegid():
            try:
                os.chown(self.path, -1, self.group_gid)
            except OSError as err:
                log.warning("cannot give %s to group %r: %s", self.path, self.cfg.group, err)
        log.info("control socket %s (mode 0660, group %s)", self.path, self.cfg.group or
                 os.getegid())
        if self.cfg.tcp_port:
            tcp = await asyncio.start_server(self._on_client, host=self.cfg.tcp_bind,
                                             port=self.cfg.tcp_port, limit=MAX_LINE_BYTES)
            self._servers.append(tcp)
            self.tcp_port = tcp.sockets[0].getsockname()[1]
            log.warning("TCP control port %s:%d open (%s)", self.cfg.tcp_bind, self.tcp_port,
                        "commands allowed" if self.cfg.tcp_allow_commands else "read-only")

    def _remove_stale(self) -> None:
        if not self.path.exists() and not self.path.is_socket():
            return
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(0.5)
            probe.connect(str(self.path))
        except OSError:
            self.path.unlink(missing_ok=True)  # nobody listens: a leftover of a crash
            return
        finally:
            probe.close()
        raise ControlError(f"control socket {self.path}: another daemon is already listening")

    @property
    def serving(self) -> bool:
        return bool(self._servers) and all(s.is_serving() for s in self._servers)

    async def close(self) -> None:
        for server in self._servers:
            server.close()
        for task in list(self._clients):
            task.cancel()
        for server in self._servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 2.0)
        self._servers.clear()
        with contextlib.suppress(OSError):
            self.path.unlink()

    def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.get_running_loop().create_task(
            self._serve(reader, writer), name=f"control-client-{id(writer):x}")
        self._clients.add(task)
        task.add_done_callback(self._clients.discard)

    def _peer(self, writer: asyncio.StreamWriter) -> Peer:
        sock: socket.socket = writer.get_extra_info("socket")
        if sock.family == socket.AF_UNIX:
            pid, uid, gid = peer_credentials(sock)
            return Peer(pid, uid, gid, "unix")
        addr = writer.get_extra_info("peername")
        return Peer(None, None, None, "tcp", f"{addr[0]}:{addr[1]}" if addr else "?")

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            peer = self._peer(writer)
            if len(self._clients) > MAX_CLIENTS:
                await _send(writer, {"ok": False, "error": "too many control clients", "code": 1})
                return
            if peer.transport == "unix":
                assert peer.uid is not None and peer.gid is not None
                allowed, why = self.policy.allows(peer.uid, peer.gid)
                if not allowed:
                    self.refused += 1
                    log.warning("control: refused %s: %s", peer.describe(), why)
                    await _send(writer, {"ok": False, "code": 1, "error":
                                         f"permission denied for uid {peer.uid}: {why}"})
                    # Closing with the client's request unread would reset the
                    # connection before it reads why; take its line first.
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(reader.readline(), 1.0)
                    return
                # The health check's own round trip every second is not news.
                level = logging.DEBUG if peer.pid == os.getpid() else logging.INFO
                log.log(level, "control: connection from %s (%s)", peer.describe(), why)
            else:
                log.info("control: connection from %s", peer.describe())
            await self._requests(reader, writer, peer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _requests(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                        peer: Peer) -> None:
        while True:
            try:
                line = await reader.readline()
            except ValueError:  # longer than MAX_LINE_BYTES: cannot resynchronise
                await _send(writer, {"ok": False, "code": 2,
                                     "error": f"request longer than {MAX_LINE_BYTES} bytes"})
                return
            if not line:
                return
            if not line.strip():
                continue
            await _send(writer, await self._dispatch(line, peer))

    async def _dispatch(self, line: bytes, peer: Peer) -> dict[str, Any]:
        try:
            req = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            return {"ok": False, "code": 2, "error": f"request is not JSON: {err}"}
        if not isinstance(req, dict):
            return {"ok": False, "code": 2, "error": "request is not a JSON object"}
        rid = req.get("id")
        cmd = req.get("cmd")
        if cmd not in COMMANDS:
            return {"id": rid, "ok": False, "code": 2,
                    "error": f"unknown command {cmd!r}; known: {', '.join(sorted(COMMANDS))}"}
        if peer.transport == "tcp" and cmd not in READ_ONLY_COMMANDS and \
                not self.cfg.tcp_allow_commands:
            return {"id": rid, "ok": False, "code": 1,
                    "error": f"{cmd} is not allowed over TCP (control.tcp_allow_commands)"}
        if cmd not in READ_ONLY_COMMANDS:
            log.info("control: %s from %s", cmd, peer.describe())
        try:
            result = await self.handler(str(cmd), req, peer)
        except Exception as err:  # a supervision point: one bad request must not kill us
            code = getattr(err, "exit_code", None)
            if isinstance(code, int):
                # Every package's error root carries exit_code: input (2) or run time (1).
                log.info("control: %s failed: %s", cmd, err)
                return {"id": rid, "ok": False, "code": code, "error": str(err)}
            log.exception("control: %s failed", cmd)
            return {"id": rid, "ok": False, "code": 1, "error": f"{type(err).__name__}: {err}"}
        return {"id": rid, "ok": True, "result": result}


async def _send(writer: asyncio.StreamWriter, obj: dict[str, Any]) -> None:
    writer.write(json.dumps(obj, separators=(",", ":"), default=str).encode() + b"\n")
    await asyncio.wait_for(writer.drain(), 10.0)


# --------------------------------------------------------------------------- client


class ControlClient:
    """Blocking client for the CLI (fast to start over SSH: stdlib only)."""

    def __init__(self, path: str | Path, timeout_s: float = 10.0) -> None:
        self.path = str(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""
        self._next_id = 1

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
            return self._sock
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect(self.path)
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
        """Send one command; the result, or raise ControlError/CommandError."""
        sock = self._connect()
        rid = self._next_id
        self._next_id += 1
        payload = json.dumps({"id": rid, "cmd": cmd, **args}).encode() + b"\n"
        try:
            sock.sendall(payload)
            reply = self._read_line(sock)
        except TimeoutError as err:
            raise ControlError(f"no reply to {cmd} from {self.path} after "
                               f"{self.timeout_s:g} s") from err
        except OSError as err:
            raise ControlError(f"control socket {self.path}: {cmd}: {err}") from err
        obj = json.loads(reply)
        if not obj.get("ok"):
            msg = str(obj.get("error", "unknown error"))
            if obj.get("code") == 2:
                raise CommandError(msg)
            raise ControlError(msg)
        result = obj.get("result", {})
        return result if isinstance(result, dict) else {"value": result}

    def _read_line(self, sock: socket.socket) -> bytes:
        while b"\n" not in self._buf:
            chunk = sock.recv(65536)
            if not chunk:
                raise ControlError(f"control socket {self.path}: the daemon closed the "
                                   "connection")
            self._buf += chunk
            if len(self._buf) > MAX_LINE_BYTES:
                raise ControlError(f"control socket {self.path}: reply too long")
        line, _, self._buf = self._buf.partition(b"\n")
        return line
