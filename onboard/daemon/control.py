"""The control socket's server, in the daemon: JSON lines over a Unix socket (and, if
configured, TCP); the line format, limits and commands are in
:mod:`onboard.common.control_protocol`, the client in :mod:`onboard.cli.control_client`.

Commands: ``status``, ``logs``, ``mission.load`` (``plan``: the plan file's JSON,
``name``: its file name — the client reads the file, so the daemon, which runs
with ``ProtectHome``, never needs to read a user's home), ``mission.start``,
``mission.pause``, ``mission.resume``, ``mission.abort``.

Access: the socket is mode 0660 and owned by the service's group, so the file
system already keeps others out; on top of that every connection's SO_PEERCRED
(pid, uid, gid) is logged and checked against root, the daemon's own user, the
configured ``allowed_uids`` and members of the group. A refused client gets one
error line and the connection is closed.

One server per socket path: :meth:`ControlServer.start` takes the path's lock
(``<socket>.lock``, :mod:`onboard.daemon.instance`) before it binds, replaces a socket
file a dead daemon left, and :meth:`ControlServer.close` removes only the socket it
bound itself, before giving the lock up.
"""

from __future__ import annotations

import array
import asyncio
import contextlib
import fcntl
import functools
import grp
import json
import logging
import os
import pwd
import socket
import struct
import termios
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.shared.errors import RiverineError
from onboard.common import control_protocol as protocol
from onboard.common.config import ControlConfig
from onboard.common.control_protocol import (
    BAD_INPUT,
    COMMANDS,
    FAILED,
    READ_ONLY_COMMANDS,
    RETRY,
    encode_reply,
)
from onboard.common.errors import ControlError
from onboard.daemon.instance import InstanceLock, socket_lock_path

log = logging.getLogger(__name__)

# Connections from others kept at once (the daemon's own health check is not counted).
# Each may buffer up to a line: 64 x 16 MiB bounds the worst case within a Pi's 4 GB
# (and only the service's group can connect at all).
MAX_CLIENTS = 64
# A client that does not read its reply within this is closed.
SEND_TIMEOUT_S = 10.0
# Pending connections the kernel queues for us: a connect to a Unix socket whose
# queue is full fails at once (EAGAIN), so a burst of clients must not fill it.
BACKLOG = 1024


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


class _CountingReader(asyncio.StreamReader):
    """A stream reader that counts the bytes its transport has handed it.

    A request can sit in here (read off the socket, its task not yet resumed) while a
    burst of newcomers is admitted: the count is how admission sees it.
    """

    received = 0
    consumed = 0

    def feed_data(self, data: bytes) -> None:  # type: ignore[override]  # it is given bytes
        self.received += len(data)
        super().feed_data(data)

    async def read(self, n: int = -1) -> bytes:
        data = await super().read(n)
        self.consumed += len(data)
        return data


def _kernel_pending(sock: socket.socket | None) -> int:
    """Bytes the kernel holds for ``sock``, not yet read (0 if it cannot say)."""
    if sock is None:
        return 0
    buf = array.array("i", [0])
    try:
        fcntl.ioctl(sock.fileno(), termios.FIONREAD, buf, True)
    except OSError:
        return 0
    return buf[0]


@dataclass(slots=True, eq=False)
class _Connection:
    """One accepted connection, as the admission policy sees it."""

    writer: asyncio.StreamWriter
    reader: asyncio.StreamReader | None = None
    task: asyncio.Task[None] | None = None
    own: bool = False
    """The daemon's own process (its health check): never counted, never evicted."""
    checked: bool = False
    """Its peer is known (``own`` is meaningful)."""
    closing: bool = False
    idle_since: float | None = field(default_factory=time.monotonic)
    """Monotonic time since which it has been waiting for (or still receiving) a request;
    None while its request is being handled. Only such connections are evicted: a
    request being handled is never cut off, a slow sender may be."""
    received_at_idle: int = 0
    """The reader's byte count when it last became idle: more since means it is sending."""
    evicted: bool = False
    """Closed to let a newcomer in: it is told so (its request, if any, was not read)."""

    def silent(self) -> bool:
        """Idle, and not one byte of a request arrived since (none read, none waiting)."""
        received = self.reader.received if isinstance(self.reader, _CountingReader) else 0
        return (self.idle_since is not None and received == self.received_at_idle
                and _kernel_pending(self.writer.get_extra_info("socket")) == 0)


class ControlServer:
    """Serves the control protocol; owns the listening sockets.

    Nobody can starve it (a crew must always be able to reach the boat): a client
    must send a request within ``protocol.IDLE_TIMEOUT_S`` of connecting (or of its last
    reply) and finish the line within ``protocol.REQUEST_TIMEOUT_S``, or it is closed; at
    most ``MAX_CLIENTS`` connections from others are kept — a newcomer beyond
    that takes the place of the connection that has waited longest without a
    complete request, and is refused with an error line only if every one of
    them has a request being handled. The daemon's own
    health check (SO_PEERCRED pid = ours) is outside the count, so its ping can
    never be locked out. Every line gets one JSON reply, errors included.
    """

    def __init__(self, cfg: ControlConfig, handler: Handler) -> None:
        self.cfg = cfg
        self.handler = handler
        self.path = Path(cfg.socket)
        self.group_gid = resolve_group(cfg.group)
        self.policy = AccessPolicy(self.group_gid, cfg.allowed_uids)
        self._servers: list[asyncio.AbstractServer] = []
        self._clients: set[asyncio.Task[None]] = set()
        self._conns: set[_Connection] = set()
        self.tcp_port: int | None = None
        self.refused = 0
        self.evicted = 0
        self.own_pid = os.getpid()  # connections from this process: the health check
        self.timed_out = 0
        self._lock = InstanceLock(socket_lock_path(self.path), f"the control socket {self.path}")
        self._bound: tuple[int, int] | None = None  # (st_dev, st_ino) of the socket we bound

    async def start(self) -> None:
        """Take the socket's lock, then bind; the socket is ours from here to close().

        Raises :class:`~onboard.daemon.instance.AlreadyRunning` (naming its pid) if
        another daemon holds the lock: then nothing of its is touched.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock.acquire(socket=str(self.path))
        try:
            await self._bind()
        except BaseException:
            await self.close()
            raise

    async def _bind(self) -> None:
        self._remove_stale()
        old_umask = os.umask(0o117)  # created 0660: no window where others may connect
        try:
            server = await asyncio.get_running_loop().create_unix_server(
                self._protocol, path=str(self.path), backlog=BACKLOG)
        finally:
            os.umask(old_umask)
        self._servers.append(server)
        st = os.stat(self.path)
        self._bound = (st.st_dev, st.st_ino)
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
            tcp = await asyncio.get_running_loop().create_server(
                self._protocol, host=self.cfg.tcp_bind, port=self.cfg.tcp_port)
            self._servers.append(tcp)
            self.tcp_port = tcp.sockets[0].getsockname()[1]
            log.warning("TCP control port %s:%d open (%s)", self.cfg.tcp_bind, self.tcp_port,
                        "commands allowed" if self.cfg.tcp_allow_commands else "read-only")

    def _remove_stale(self) -> None:
        """With the lock held, a socket file left at the path is a dead daemon's: remove it.

        Unless something answers on it: a process that does not take the lock (a riverine
        from before the lock) is serving there, and its socket is left alone.
        """
        if not self.path.exists() and not self.path.is_socket():
            return
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(2.0)
            probe.connect(str(self.path))
        except OSError:
            log.info("control socket %s: removing what a daemon that is gone left behind",
                     self.path)
            self.path.unlink(missing_ok=True)
            return
        finally:
            probe.close()
        raise ControlError(f"control socket {self.path}: a process that does not hold its lock "
                           f"({self._lock.path}) is listening on it; left alone")

    @property
    def lock_path(self) -> Path:
        return self._lock.path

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
        bound, self._bound = self._bound, None
        if bound is not None:
            # Only the socket this server bound (a file put there since is not ours)
            # and only while its lock is held: a successor may bind the moment it goes.
            with contextlib.suppress(OSError):
                st = os.stat(self.path)
                if (st.st_dev, st.st_ino) == bound:
                    self.path.unlink()
        self._lock.release()

    def _protocol(self) -> asyncio.StreamReaderProtocol:
        """What ``asyncio.start_server`` builds, with a reader that counts its bytes."""
        reader = _CountingReader(limit=protocol.MAX_LINE_BYTES)
        return asyncio.StreamReaderProtocol(reader, self._on_client)

    def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = _Connection(writer, reader)
        task = asyncio.get_running_loop().create_task(
            self._serve(reader, conn), name=f"control-client-{id(writer):x}")
        conn.task = task
        self._clients.add(task)
        self._conns.add(conn)
        task.add_done_callback(functools.partial(self._forget, conn))

    def _forget(self, conn: _Connection, task: asyncio.Task[None]) -> None:
        self._clients.discard(task)
        self._conns.discard(conn)

    def _peer(self, writer: asyncio.StreamWriter) -> Peer:
        sock: socket.socket = writer.get_extra_info("socket")
        if sock.family == socket.AF_UNIX:
            pid, uid, gid = peer_credentials(sock)
            return Peer(pid, uid, gid, "unix")
        addr = writer.get_extra_info("peername")
        return Peer(None, None, None, "tcp", f"{addr[0]}:{addr[1]}" if addr else "?")

    def _admit(self, conn: _Connection) -> bool:
        """Make room for ``conn``: evict the longest-idle other connection if needed."""
        # Connections not yet checked are decided when their turn comes, like this one.
        others = [c for c in self._conns
                  if c.checked and not c.own and not c.closing and c is not conn]
        if len(others) < MAX_CLIENTS:
            return True
        idle = [c for c in others if c.idle_since is not None]
        if not idle:
            return False
        # One that has sent nothing goes first: a client whose request is on its way
        # (read off the socket or waiting in the kernel, its task not yet run) stays,
        # however long a crowd that reconnects in bursts has kept it waiting.
        silent = [c for c in idle if c.silent()]
        victim = min(silent or idle, key=lambda c: c.idle_since or 0.0)
        victim.closing = True
        victim.evicted = True
        self.evicted += 1
        level = logging.WARNING if self.evicted == 1 else logging.DEBUG
        log.log(level, "control: %d connections: closing the one idle longest to let a new "
                "client in (%d so far)", len(others), self.evicted)
        victim.idle_since = None
        if victim.task is not None:
            victim.task.cancel()
        return True

    async def _serve(self, reader: asyncio.StreamReader, conn: _Connection) -> None:
        writer = conn.writer
        try:
            peer = self._peer(writer)
            conn.own = peer.pid == self.own_pid
            if peer.transport == "unix":
                assert peer.uid is not None and peer.gid is not None
                allowed, why = self.policy.allows(peer.uid, peer.gid)
                if not allowed:  # before admission: an outsider never displaces anyone
                    conn.closing = True
                    self.refused += 1
                    log.warning("control: refused %s: %s", peer.describe(), why)
                    await _refuse(reader, writer, retry=False, why=
                                  f"permission denied for uid {peer.uid}: {why}")
                    return
                # Connections are not news (the health check makes one a second, a crowd
                # of idle clients many more); commands are logged with their peer.
                log.debug("control: connection from %s (%s)", peer.describe(), why)
            else:
                log.info("control: connection from %s", peer.describe())
            conn.checked = True
            if not conn.own and not self._admit(conn):
                conn.closing = True
                self.refused += 1
                await _refuse(reader, writer, retry=True, why=f"too many control clients ({MAX_CLIENTS} busy); "
                              "try again")
                return
            await self._requests(reader, conn, peer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        except asyncio.CancelledError:
            if not conn.evicted:
                raise
            # Not a word of its request was acted on: say so, and it may send it again.
            with contextlib.suppress(Exception):
                writer.write(encode_reply({
                    "id": None, "ok": False, "code": FAILED, RETRY: True,
                    "error": f"closed to let a new client in ({MAX_CLIENTS} connections "
                             "waiting); the request was not read: send it again"}))
        except TimeoutError:
            self.timed_out += 1
            log.debug("control: a client did not read its reply within %g s", SEND_TIMEOUT_S)
        except Exception as err:  # supervision point: one client must never take the server down
            log.error("control: connection failed: %s: %s", type(err).__name__, err,
                      exc_info=err)
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _requests(self, reader: asyncio.StreamReader, conn: _Connection,
                        peer: Peer) -> None:
        lines = _LineReader(reader)
        while True:
            conn.idle_since = time.monotonic()
            if isinstance(conn.reader, _CountingReader):
                # What was read but is not yet a whole line is a request on its way.
                conn.received_at_idle = conn.reader.consumed - len(lines.buf)
            try:
                line = await lines.next_line(protocol.IDLE_TIMEOUT_S, protocol.REQUEST_TIMEOUT_S)
            except _LineTimeout as err:
                self.timed_out += 1
                log.log(logging.DEBUG if err.idle else logging.INFO, "control: %s: closing", err)
                return
            finally:
                conn.idle_since = None
            if line is None:
                return
            if line is _TOO_LONG:
                await _send(conn.writer, {"id": None, "ok": False, "code": BAD_INPUT,
                                          "error": f"request longer than {protocol.MAX_LINE_BYTES}"
                                                   " bytes (the control socket's request limit,"
                                                   f" {protocol.MAX_LINE_BYTES // 2**20} MiB)"})
                continue
            if not line.strip():
                continue
            await _send(conn.writer, await self._dispatch(line, peer))

    async def _dispatch(self, line: bytes, peer: Peer) -> dict[str, Any]:
        try:
            req = json.loads(line, parse_constant=_reject_constant)
        except (UnicodeDecodeError, ValueError) as err:  # JSONDecodeError is a ValueError
            return {"id": None, "ok": False, "code": BAD_INPUT, "error": f"request is not JSON: {err}"}
        except RecursionError:
            return {"id": None, "ok": False, "code": BAD_INPUT,
                    "error": "request is not JSON this daemon accepts: nested too deeply"}
        if not isinstance(req, dict):
            return {"id": None, "ok": False, "code": BAD_INPUT, "error": "request is not a JSON object"}
        rid = req.get("id")
        if rid is not None and (isinstance(rid, bool) or not isinstance(rid, int | str)):
            return {"id": None, "ok": False, "code": BAD_INPUT,
                    "error": f"request id must be a number or a string, got {_short(rid)}"}
        cmd = req.get("cmd")
        if not isinstance(cmd, str) or cmd not in COMMANDS:
            return {"id": rid, "ok": False, "code": BAD_INPUT,
                    "error": f"unknown command {_short(cmd)}; known: {', '.join(sorted(COMMANDS))}"}
        if peer.transport == "tcp" and cmd not in READ_ONLY_COMMANDS and \
                not self.cfg.tcp_allow_commands:
            return {"id": rid, "ok": False, "code": FAILED,
                    "error": f"{cmd} is not allowed over TCP (control.tcp_allow_commands)"}
        if cmd not in READ_ONLY_COMMANDS:
            log.info("control: %s from %s", cmd, peer.describe())
        try:
            result = await self.handler(cmd, req, peer)
        except RiverineError as err:  # the one root carries exit_code: input (2), run time (1)
            log.info("control: %s failed: %s", cmd, err)
            return {"id": rid, "ok": False, "code": err.exit_code, "error": str(err)}
        except Exception as err:  # a supervision point: one bad request must not kill us
            log.exception("control: %s failed", cmd)
            return {"id": rid, "ok": False, "code": FAILED, "error": f"{type(err).__name__}: {err}"}
        return {"id": rid, "ok": True, "result": result}


class _LineTimeout(Exception):
    def __init__(self, idle: bool, seconds: float) -> None:
        self.idle = idle
        what = "no request" if idle else "the request was not complete"
        super().__init__(f"{what} within {seconds:g} s")


_TOO_LONG = b"<too long>"


class _LineReader:
    """Request lines from a stream, bounded in size and time.

    Its own buffer (not ``StreamReader.readline``) so that an over-long line can be
    skipped up to its newline, whatever the chunking: its sender then reads the
    reason, and the next request on the connection is served as usual.
    """

    def __init__(self, reader: asyncio.StreamReader) -> None:
        self.reader = reader
        self.buf = bytearray()

    async def next_line(self, idle_s: float, request_s: float) -> bytes | None:
        """The next line; ``_TOO_LONG`` for one over the limit, None at end of stream."""
        loop = asyncio.get_running_loop()
        deadline: float | None = None
        too_long = False
        scanned = 0  # the buffer before this has no newline: never scan it twice
        while True:
            nl = self.buf.find(b"\n", scanned)
            if nl >= 0:
                line = bytes(self.buf[:nl + 1])
                del self.buf[:nl + 1]
                return _TOO_LONG if too_long or nl > protocol.MAX_LINE_BYTES else line
            if len(self.buf) > protocol.MAX_LINE_BYTES:
                too_long = True
                self.buf.clear()  # keep discarding up to the newline
            scanned = len(self.buf)
            if self.buf or too_long:
                if deadline is None:
                    deadline = loop.time() + request_s
                wait = deadline - loop.time()
            else:
                wait = idle_s
            try:
                chunk = await asyncio.wait_for(self.reader.read(1 << 16), max(0.0, wait))
            except TimeoutError as err:
                idle = deadline is None
                raise _LineTimeout(idle, idle_s if idle else request_s) from err
            if not chunk:
                return None
            self.buf += chunk


def _reject_constant(name: str) -> Any:
    # NaN and Infinity are not JSON: echoing them back would make the reply invalid too.
    raise ValueError(f"{name} is not a JSON value")


def _short(x: object, limit: int = 60) -> str:
    text = repr(x)
    return text if len(text) <= limit else text[:limit - 3] + "..."


async def _refuse(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, *,
                  retry: bool, why: str) -> None:
    """One error line, then close; cheap and bounded (a second at most). ``retry``: the
    refusal is of the moment (the client may send the request again), not of who it is."""
    await _send(writer, {"id": None, "ok": False, "code": FAILED, RETRY: retry, "error": why},
                timeout_s=1.0)
    # Closing with the client's request unread would break its pipe before it reads
    # why: take (a bounded piece of) its line first.
    with contextlib.suppress(Exception):
        await asyncio.wait_for(reader.read(1 << 16), 1.0)


async def _send(writer: asyncio.StreamWriter, obj: dict[str, Any],
                timeout_s: float | None = None) -> None:
    writer.write(encode_reply(obj))
    await asyncio.wait_for(writer.drain(), SEND_TIMEOUT_S if timeout_s is None else timeout_s)
