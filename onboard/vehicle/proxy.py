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
