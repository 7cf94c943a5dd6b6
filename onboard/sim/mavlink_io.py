"""MAVLink transports for the simulator, opened by MAVSDK-style URLs.

``tcpin://HOST:PORT`` (a server; every client is its own channel, like ArduPilot's
SITL ports), ``tcpout://HOST:PORT`` (connect and reconnect), ``udpin://HOST:PORT``
(bind; talk to whoever sent last) and ``udpout://HOST:PORT`` (send to that address;
``udp://`` is ``udpin://`` and ``tcp://`` is ``tcpout://``, as MAVSDK reads them:
:func:`onboard.vehicle.urls.parse_endpoint`) and ``serial://PATH:BAUD`` (a pty published at PATH, as the
autopilot's UART: :class:`PtyLink`). Port 0 binds a free port; :attr:`Endpoint.url`
then names the real one. Frames are MAVLink 2 from sysid 1 / compid 1, one encoder per channel
(so sequence numbers are per channel, as on the autopilot).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import random
import socket
import termios
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from drivers.shared.backoff import Backoff
from onboard.sim.errors import SimConfigError, SimRuntimeError
from onboard.sim.serialport import PtyDevice
from onboard.vehicle.urls import parse_endpoint

log = logging.getLogger(__name__)

#: Bytes queued for a slow TCP client before frames are dropped (and counted):
#: about 2 s of a busy link; a real telemetry radio drops too.
MAX_TCP_BACKLOG = 256 * 1024
#: Periodic telemetry is skipped (and counted) while more than this is queued, as
#: ArduPilot sends a stream message only when the port has room for it: a reply
#: (MISSION_REQUEST, COMMAND_ACK) then waits behind at most this much, not behind
#: seconds of queued telemetry. At 60x the streams outrun a starved client: before
#: this, a MAVSDK mission upload timed out five times running in CI.
STREAM_BACKLOG = 8 * 1024
#: The kernel's send buffer for a TCP client (Linux doubles it): bounds what waits
#: there unseen by the backlog checks above (autotuned, it grows to megabytes).
TCP_SNDBUF = 32 * 1024
#: Unread bytes in the autopilot's pty after which old ones are discarded, as a UART's
#: receiver overruns when nobody reads it (a daemon killed): nearly the tty's 4 KiB.
PTY_STALE_BYTES = 3072

Handler = Callable[["Channel", Any], None]


class Channel:
    """One MAVLink conversation: an encoder/decoder pair and per-channel stream rates."""

    def __init__(self, name: str, write: Callable[[bytes], None],
                 backlog: Callable[[], int] | None = None) -> None:
        self.name = name
        self._write = write
        self._backlog = backlog
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.streams: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        self.last_sent: dict[int, float] = {}  # stream message id -> simulated time it went
        self.sent = 0
        self.dropped = 0
        self.skipped = 0  # stream messages not sent: the link had no room
        self.received = 0
        self.bad = 0

    def send(self, msg: Any) -> None:
        try:
            self._write(msg.pack(self.mav))
            self.sent += 1
        except (OSError, RuntimeError) as err:
            self.dropped += 1
            log.debug("%s: send failed: %s", self.name, err)

    def send_stream(self, msg: Any) -> bool:
        if self._backlog is not None and self._backlog() > STREAM_BACKLOG:
            self.skipped += 1
            return False
        self.send(msg)
        return True

    def feed(self, data: bytes) -> list[Any]:
        msgs = self.mav.parse_buffer(data) or []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            self.received += 1
            out.append(m)
        return out


@dataclass
class Endpoint:
    """A listening or connecting transport; :attr:`url` is what it really uses."""

    kind: str
    host: str
    port: int
    channels: list[Channel] = field(default_factory=list)
    closers: list[Callable[[], None]] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"{self.kind}://{self.host}:{self.port}"

    @property
    def client_url(self) -> str:
        """The MAVSDK URL a client uses to reach this endpoint."""
        if self.kind == "serial":
            return self.url
        peer = {"tcpin": "tcpout", "tcpout": "tcpin", "udpin": "udpout", "udpout": "udpin"}[self.kind]
        return f"{peer}://{self.host}:{self.port}"

    def close(self) -> None:
        for c in self.closers:
            try:
                c()
            except (OSError, RuntimeError) as err:
                log.debug("close %s: %s", self.url, err)


def parse_url(url: str) -> tuple[str, str, int]:
    """An endpoint to open (``--listen``): kind, host (or device) and port (or baud rate)."""
    try:
        ep = parse_endpoint(url)
        if ep.kind == "serial" and getattr(termios, f"B{ep.port}", None) is None:
            raise ValueError("expected serial:///ABSOLUTE/PATH:BAUD with a standard baud rate")
    except ValueError as err:
        raise SimConfigError(f"--listen {url!r}: {err}") from err
    return ep.kind, ep.host, ep.port


class Transports:
    """All MAVLink endpoints of one simulator; new channels are announced to ``on_channel``."""

    def __init__(self, on_message: Handler, on_channel: Callable[[Channel], None],
                 on_close: Callable[[Channel], None]) -> None:
        self.on_message = on_message
        self.on_channel = on_channel
        self.on_close = on_close
        self.endpoints: list[Endpoint] = []
        self.serial: list[PtyLink] = []
        self._tasks: set[asyncio.Task[None]] = set()

    async def open(self, url: str) -> Endpoint:
        kind, host, port = parse_url(url)
        ep = Endpoint(kind, host, port)
        try:
            if kind == "tcpin":
                await self._tcpin(ep)
            elif kind == "tcpout":
                self._spawn(self._tcpout(ep), f"mavlink-{ep.url}")
            elif kind == "serial":
                self.serial.append(PtyLink(self, ep))
            else:
                await self._udp(ep)
        except OSError as err:
            raise SimRuntimeError(f"--listen {url}: cannot open: {err}") from err
        self.endpoints.append(ep)
        return ep

    def _spawn(self, coro: Any, name: str) -> None:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def close(self) -> None:
        for ep in self.endpoints:
            ep.close()
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        # gather, not ``except CancelledError: pass``: if close() itself is
        # cancelled, that cancellation propagates instead of being swallowed.
        for t, result in zip(tasks, await asyncio.gather(*tasks, return_exceptions=True), strict=True):
            if isinstance(result, Exception):
                log.warning("%s ended with %s: %s", t.get_name(), type(result).__name__, result)

    # -- TCP ----------------------------------------------------------------------------

    async def _tcpin(self, ep: Endpoint) -> None:
        async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            peer = writer.get_extra_info("peername")
            await self._serve_stream(ep, f"{ep.url}<-{peer[0]}:{peer[1]}", reader, writer)

        server = await asyncio.start_server(client, ep.host, ep.port)
        ep.port = int(server.sockets[0].getsockname()[1])
        ep.closers.append(server.close)

    async def _tcpout(self, ep: Endpoint) -> None:
        backoff = Backoff(0.5, 5.0)
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError as err:
                log.debug("%s: connect failed: %s", ep.url, err)
                await asyncio.sleep(backoff.take())
                continue
            backoff.reset()
            await self._serve_stream(ep, ep.url, reader, writer)
            await asyncio.sleep(backoff.delay_s)

    async def _serve_stream(self, ep: Endpoint, name: str, reader: asyncio.StreamReader,
                            writer: asyncio.StreamWriter) -> None:
        def write(data: bytes) -> None:
            if writer.is_closing():
                raise RuntimeError("closed")
            if writer.transport.get_write_buffer_size() > MAX_TCP_BACKLOG:
                raise RuntimeError("backlog full")
            writer.write(data)

        sock = writer.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, TCP_SNDBUF)
        ch = Channel(name, write, writer.transport.get_write_buffer_size)
        ep.channels.append(ch)
        self.on_channel(ch)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                for m in ch.feed(data):
                    self.on_message(ch, m)
        except (ConnectionError, OSError) as err:
            log.debug("%s: %s", name, err)
        finally:
            ep.channels.remove(ch)
            self.on_close(ch)
            writer.close()

    # -- UDP ----------------------------------------------------------------------------

    async def _udp(self, ep: Endpoint) -> None:
        loop = asyncio.get_running_loop()
        outer = self
        target: list[tuple[str, int] | None] = [None]
        transport_box: list[asyncio.DatagramTransport] = []

        def write(data: bytes) -> None:
            if target[0] is None or not transport_box:
                return  # udpin: nobody has spoken yet
            transport_box[0].sendto(data, target[0])

        ch = Channel(ep.url, write)

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                if ep.kind == "udpin":
                    target[0] = addr
                for m in ch.feed(data):
                    outer.on_message(ch, m)

            def error_received(self, exc: Exception) -> None:
                log.debug("%s: %s", ep.url, exc)

        if ep.kind == "udpin":
            transport, _ = await loop.create_datagram_endpoint(Proto, local_addr=(ep.host, ep.port))
            ep.port = int(transport.get_extra_info("sockname")[1])
        else:
            transport, _ = await loop.create_datagram_endpoint(Proto, local_addr=("0.0.0.0", 0))
            target[0] = (ep.host, ep.port)
        transport_box.append(transport)
        ep.channels.append(ch)
        ep.closers.append(transport.close)
        self.on_channel(ch)



# -- serial -----------------------------------------------------------------------------

class PtyLink:
    """The autopilot's UART as a pty published at ``ep.host`` (a symlink), ``ep.port`` baud.

    One channel for its whole life, as a UART has: nothing announces a reader coming or
    going. Faults a serial line has and a socket has not: :meth:`hangup` (the cable
    pulled / the adapter unplugged: the pty is closed, readers get EIO, the path goes),
    :meth:`plug`, and :meth:`set_baud` (the autopilot's port speed). A pty carries
    bytes at any speed, so a mismatch between the speed the reader set (termios, shared
    by both ends of a pty) and the autopilot's is played as a UART plays it: the reader
    gets noise, not MAVLink, and what it sends is noise to the autopilot.
    """

    def __init__(self, transports: Transports, ep: Endpoint) -> None:
        self.ep = ep
        self.baud = ep.port
        self._on_message = transports.on_message
        self.dev = PtyDevice(ep.host, ep.port, stale_bytes=PTY_STALE_BYTES)
        self.channel = Channel(ep.url, self._write, self.dev.unread)
        self._rng = random.Random(ep.host)
        self.garbled = 0
        ep.channels.append(self.channel)
        ep.closers.append(self.close)
        transports.on_channel(self.channel)
        self._watch()

    def _watch(self) -> None:
        if self.dev.master is not None:
            asyncio.get_running_loop().add_reader(self.dev.master, self._readable)

    def _mismatched(self) -> bool:
        speed = self.dev.reader_speed()
        return speed is not None and speed != getattr(termios, f"B{self.baud}", None)

    def _write(self, data: bytes) -> None:
        if not self.dev.present:
            raise RuntimeError("unplugged")
        if self._mismatched():
            self.garbled += len(data)
            data = self._rng.randbytes(len(data))
        self.dev.write(data)

    def _readable(self) -> None:
        fd = self.dev.master
        if fd is None:
            return
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO: nobody has the slave open (besides us); nothing to read
        if not data or self._mismatched():
            return
        for m in self.channel.feed(data):
            self._on_message(self.channel, m)

    def hangup(self) -> None:
        if self.dev.master is not None:
            asyncio.get_running_loop().remove_reader(self.dev.master)
        self.dev.hangup()

    def plug(self) -> None:
        if not self.dev.present:
            self.dev.plug()
            self._watch()

    def set_baud(self, baud: int) -> None:
        if getattr(termios, f"B{baud}", None) is None:
            raise SimConfigError(f"uart_baud {baud}: not a standard baud rate")
        self.baud = baud

    def close(self) -> None:
        with contextlib.suppress(RuntimeError):  # the loop may be closed already
            self.hangup()
        self.dev.close()
