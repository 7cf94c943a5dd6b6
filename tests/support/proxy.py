"""A TCP relay between the daemon and an autopilot, for bench tests and fault injection.

It sits in front of any TCP MAVLink endpoint (the simulator or a real ArduPilot
SITL) and can throttle each direction to a serial baud rate (10 bits per byte,
8N1, as a telemetry radio would) and cut the link for a while (bytes are
discarded, as a radio out of range loses them). Listening on port 0, so tests
never collide on fixed ports.

With ``sniff=True`` it also decodes what the daemon sends (pymavlink) and counts
it by message name in ``sent`` (commands also as ``"COMMAND_LONG:176"``) — how the tests prove that a rejected plan sent
nothing and that a re-attach did not re-upload, on any backend.

A connection closed or reset on one side is closed on the other: ArduPilot SITL
serves one client per TCP port, and a dead client's upstream connection left open
would keep the next one waiting.

Buffers are bounded: when the throttled direction is more than
``max_backlog_bytes`` behind, the oldest bytes are dropped and counted — a radio
loses packets, it does not queue minutes of telemetry.

:class:`PtyBridge` puts a pty in front of any TCP endpoint (this proxy, a SITL port):
the autopilot's UART as the link sees it on the boat (``serial://PATH:BAUD``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


class LinkProxy:
    def __init__(
        self,
        upstream_host: str,
        upstream_port: int,
        *,
        baud: int | None = None,
        max_backlog_bytes: int = 16384,
        listen_host: str = "127.0.0.1",
        sniff: bool = False,
    ) -> None:
        self.upstream = (upstream_host, upstream_port)
        self.baud = baud
        self.max_backlog_bytes = max_backlog_bytes
        self.listen_host = listen_host
        self.port = 0
        self.dropped_bytes = 0
        self.forwarded_bytes = 0
        self.connections = 0
        self._cut_until = 0.0
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._writers: list[asyncio.StreamWriter] = []
        self.sent: Counter[str] = Counter()
        self._upstream_writers: list[asyncio.StreamWriter] = []
        self._sniff = sniff
        self._parser: Any = None
        self.on_sent: Callable[[Any], None] | None = None
        """Called (sniffing only) with each message the daemon sends, before it is
        forwarded: what it injects reaches the vehicle first (a test's operator acting
        at an exact step of a sequence)."""

    @property
    def url(self) -> str:
        return f"tcpout://{self.listen_host}:{self.port}"

    async def start(self) -> LinkProxy:
        self._server = await asyncio.start_server(self._client, self.listen_host, 0)
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, OSError):
                await t
        for w in self._writers:
            w.close()
        if self._server is not None:
            await self._server.wait_closed()

    async def __aenter__(self) -> LinkProxy:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the vehicle on every connection, as if from another GCS
        sharing the radio (how tests play the operator on any backend)."""
        for w in self._upstream_writers:
            if not w.is_closing():
                w.write(data)

    def cut(self, seconds: float) -> None:
        """Lose everything in both directions for ``seconds`` (wall time)."""
        self._cut_until = time.monotonic() + seconds

    @property
    def is_cut(self) -> bool:
        return time.monotonic() < self._cut_until

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        try:
            ureader, uwriter = await asyncio.open_connection(*self.upstream)
        except OSError as err:
            log.warning("proxy: cannot reach %s:%d: %s", *self.upstream, err)
            writer.close()
            return
        self._writers += [writer, uwriter]
        self._upstream_writers.append(uwriter)
        pair = (writer, uwriter)

        def done(t: asyncio.Task[None]) -> None:
            self._tasks.discard(t)
            # One side gone (a daemon killed, an autopilot rebooting) ends the pair: the
            # other side sees its connection close. Left open, the upstream connection of
            # a dead client holds an autopilot that serves one client per port (SITL's
            # SERIAL0) and the next client is never answered.
            for w in pair:
                w.close()
            for lst in (self._writers, self._upstream_writers):
                for w in pair:
                    if w in lst:
                        lst.remove(w)

        for r, w, name in ((reader, uwriter, "up"), (ureader, writer, "down")):
            t = asyncio.create_task(self._pump(r, w, name == "up"), name=f"proxy-{name}")
            self._tasks.add(t)
            t.add_done_callback(done)

    def _count(self, chunk: bytes) -> None:
        if self._parser is None:
            from pymavlink.dialects.v20 import ardupilotmega

            self._parser = ardupilotmega.MAVLink(None)
            self._parser.robust_parsing = True
        for msg in self._parser.parse_buffer(chunk) or []:
            kind = msg.get_type()
            self.sent[kind] += 1
            if kind in ("COMMAND_LONG", "COMMAND_INT"):
                self.sent[f"{kind}:{msg.command}"] += 1
            if self.on_sent is not None:
                self.on_sent(msg)

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, upstream: bool) -> None:
        backlog: deque[bytes] = deque()
        size = 0
        data_ready = asyncio.Event()
        eof = False

        async def read() -> None:
            nonlocal size, eof
            while True:
                try:
                    chunk = await reader.read(4096)
                except (ConnectionError, OSError):
                    # A reset (a process killed with unread data sends RST, not FIN)
                    # ends this direction as an orderly close does.
                    chunk = b""
                if not chunk:
                    eof = True
                    data_ready.set()
                    return
                if self.is_cut:
                    self.dropped_bytes += len(chunk)
                    continue
                if upstream and self._sniff:
                    self._count(chunk)
                backlog.append(chunk)
                size += len(chunk)
                while size > self.max_backlog_bytes and backlog:
                    old = backlog.popleft()
                    size -= len(old)
                    self.dropped_bytes += len(old)
                data_ready.set()

        rt = asyncio.create_task(read(), name="proxy-read")
        try:
            byte_s = self.baud / 10.0 if self.baud else None
            next_t = 0.0
            while True:
                await data_ready.wait()
                data_ready.clear()
                # The line's clock starts again only after it was idle: while bytes wait,
                # a late wake-up (a loaded machine) is caught up by the next pieces going
                # out at once, as a UART keeps sending at its baud rate. Restarting it at
                # every chunk lost each wake-up's lateness: under load the "19200 baud"
                # radio carried 89 % of that, and the telemetry queued behind delayed
                # MISSION_REQUESTs past MAVSDK's timeouts (uploads failed: TIMEOUT, in CI).
                next_t = max(next_t, time.monotonic())
                while backlog:
                    chunk = backlog.popleft()
                    size -= len(chunk)
                    if self.is_cut:
                        self.dropped_bytes += len(chunk)
                        continue
                    if byte_s is not None:
                        # Pace in small slices against a deadline (sleep overshoot does not
                        # accumulate); an idle line does not bank credit (above).
                        for i in range(0, len(chunk), 64):
                            piece = chunk[i : i + 64]
                            next_t += len(piece) / byte_s
                            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
                            writer.write(piece)
                            await writer.drain()
                    else:
                        writer.write(chunk)
                        await writer.drain()
                    self.forwarded_bytes += len(chunk)
                if eof:
                    return
        except (ConnectionError, OSError):
            return
        finally:
            rt.cancel()
            with contextlib.suppress(asyncio.CancelledError, OSError):
                await rt
            writer.close()


class PtyBridge:
    """A TCP MAVLink endpoint (a :class:`LinkProxy`, a SITL port) seen through a pty, as
    the autopilot's UART: its slave is published at ``path`` (a symlink) and carries the
    bytes both ways unchanged, the way a companion computer's UART carries them.

    A UART outlives what is at its far end: when the TCP side closes (an autopilot
    rebooting, a proxy dropping a pair) the pty stays and the bridge connects again; the
    reader sees silence, then MAVLink. Unread bytes beyond ``stale_bytes`` are discarded,
    as a UART's receiver overruns when nobody reads it.
    """

    def __init__(self, host: str, port: int, path: str, *, baud: int = 921600,
                 stale_bytes: int = 3072) -> None:
        self.upstream = (host, port)
        self.path = path
        self.baud = baud
        self.stale_bytes = stale_bytes
        self.master: int | None = None
        self.slave: int | None = None
        self.connections = 0
        self.dropped_bytes = 0
        self._task: asyncio.Task[None] | None = None

    @property
    def url(self) -> str:
        return f"serial://{self.path}:{self.baud}"

    async def start(self) -> PtyBridge:
        import os
        import termios
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        speed = getattr(termios, f"B{self.baud}")
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        tmp = f"{self.path}.tmp{os.getpid()}"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._task = asyncio.create_task(self._run(), name=f"pty-bridge-{self.path}")
        return self

    async def close(self) -> None:
        import os

        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None

    async def __aenter__(self) -> PtyBridge:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _run(self) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection(*self.upstream)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            self.connections += 1
            try:
                await self._pump(reader, writer)
            finally:
                writer.close()
            await asyncio.sleep(0.1)

    def _unread(self) -> int:
        import fcntl
        import struct
        import termios

        assert self.slave is not None
        return int(struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0])

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        import os
        import termios

        loop = asyncio.get_running_loop()
        master, slave = self.master, self.slave
        assert master is not None and slave is not None

        def readable() -> None:
            try:
                data = os.read(master, 4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # EIO: the reader closed the slave; we hold it, so it passes
            if data and not writer.is_closing():
                writer.write(data)

        loop.add_reader(master, readable)
        try:
            while True:
                chunk = await reader.read(4096)
                if not chunk:
                    return
                if self._unread() > self.stale_bytes:
                    self.dropped_bytes += self._unread()
                    termios.tcflush(slave, termios.TCIFLUSH)
                view = memoryview(chunk)
                while view:
                    try:
                        n = os.write(master, view)
                        view = view[n:]
                    except BlockingIOError:
                        self.dropped_bytes += len(view)
                        break
        except (ConnectionError, OSError):
            return
        finally:
            loop.remove_reader(master)
