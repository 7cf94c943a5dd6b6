"""The live view's front door: one TCP port that takes a Foxglove WebSocket client
offering either name of the protocol, and relays it to the SDK's server.

The Foxglove WebSocket protocol has two names for one protocol: ``foxglove.websocket.v1``
(the spec's, offered by the npm ``@foxglove/ws-protocol`` client, Lichtblick and
Foxglove Studio before the SDK) and ``foxglove.sdk.v1`` (the ``foxglove-sdk``'s; every
SDK release names only this one and answers HTTP 400 to the older name, with no
setting to change it). So the SDK's server listens on a loopback port of its own and
this gate owns the crew's port: it reads the client's HTTP upgrade request, answers
in the first name it offered that the gate knows (asking the SDK in ``foxglove.sdk.v1``
when the client offered ``foxglove.websocket.v1``: ``Sec-WebSocket-Accept`` depends on
the key only, so the rest of the SDK's answer stands), and from then on copies bytes
both ways. WebSocket frames do not carry the subprotocol's name, so nothing after the
handshake is parsed or rewritten.

A client offering neither name, or plain HTTP (a browser on the port), gets a clear
HTTP refusal from the gate and never reaches the SDK (which would log every retry);
the gate logs each kind of refusal once, at WARNING, then at DEBUG, and counts them.

Runs in its own thread and event loop, like the SDK's own threads: a slow viewer
never delays the daemon's loop. Bounded: at most :data:`MAX_CLIENTS` viewers, a
request head of at most :data:`MAX_HEAD_BYTES`, and per viewer and direction the
stream reader's buffer (reading pauses above 2 x :data:`CHUNK_BYTES`), one chunk in
hand and the transport's 64 KiB high-water mark: a few hundred kB.
A viewer that does not read is not buffered for: the gate stops reading from the
SDK, whose per-client queue then drops the oldest messages (the SDK's policy).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass

log = logging.getLogger(__name__)

#: The spec's name (``@foxglove/ws-protocol``, Lichtblick, Foxglove Studio).
SPEC_NAME = "foxglove.websocket.v1"
#: The names the pinned foxglove-sdk (0.30) answers in (tests/test_live_view.py checks):
#: ``foxglove.sdk.v1`` is the spec's protocol renamed; ``foxglove.sdk.v1.1`` a newer
#: revision of the SDK's own (schemas advertised apart from channels), passed on as offered.
SDK_NAMES = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
#: Every name the gate takes, for messages.
ACCEPTED = (SPEC_NAME, *SDK_NAMES)

MAX_CLIENTS = 16
MAX_HEAD_BYTES = 16 * 1024
CHUNK_BYTES = 64 * 1024
#: A client must send its upgrade request, and the SDK answer it, within this.
HANDSHAKE_TIMEOUT_S = 10.0
#: On stop, how long viewers get to finish their close handshakes before they are cut.
STOP_GRACE_S = 1.0
#: Kinds of refusal remembered for log-once (beyond that every refusal logs at DEBUG).
MAX_LOGGED_KINDS = 64


@dataclass(frozen=True, slots=True)
class Head:
    """An HTTP/1.1 request or response head: its first line and its header lines."""

    first: str
    headers: tuple[tuple[str, str], ...]

    @classmethod
    def parse(cls, raw: bytes) -> Head:
        lines = raw.decode("latin-1").split("\r\n")
        headers = []
        for line in lines[1:]:
            if not line:
                continue
            name, sep, value = line.partition(":")
            if not sep:
                raise ValueError(f"header line without a colon: {line[:60]!r}")
            headers.append((name.strip(), value.strip()))
        return cls(lines[0], tuple(headers))

    def get_all(self, name: str) -> list[str]:
        return [v for k, v in self.headers if k.lower() == name.lower()]

    def tokens(self, name: str) -> list[str]:
        """The comma-separated values of every ``name`` header, in order."""
        return [t.strip() for v in self.get_all(name) for t in v.split(",") if t.strip()]

    def replace(self, name: str, value: str) -> Head:
        kept = tuple((k, v) for k, v in self.headers if k.lower() != name.lower())
        return Head(self.first, (*kept, (name, value)))

    def to_bytes(self) -> bytes:
        lines = [self.first, *(f"{k}: {v}" for k, v in self.headers), "", ""]
        return "\r\n".join(lines).encode("latin-1")


def choose(offered: list[str]) -> tuple[str, str] | None:
    """(the name to answer the client in, the name to ask the SDK in), or None.

    The first name the client offered that the gate knows, as a client lists its
    preferences first.
    """
    for name in offered:
        if name == SPEC_NAME:
            return name, SDK_NAMES[0]
        if name in SDK_NAMES:
            return name, name
    return None


def refusal(status: str, text: str, extra: tuple[tuple[str, str], ...] = ()) -> bytes:
    body = (text + "\n").encode()
    head = Head(f"HTTP/1.1 {status}", (
        ("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body))),
        ("Connection", "close"), *extra))
    return head.to_bytes() + body


class LiveGate:
    """Accepts viewers on ``bind:port`` and relays them to the SDK on 127.0.0.1:``upstream_port``."""

    def __init__(self, bind: str, port: int, upstream_port: int) -> None:
        self.bind = bind
        self.requested_port = port
        self.upstream_port = upstream_port
        self.port = 0
        self.clients = 0  # viewers connected through the gate now
        self.accepted = 0  # since start
        self.refused = 0  # since start
        self._logged: set[str] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._stopping: asyncio.Event

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Listen (in a thread of its own); raises OSError if the port cannot be opened."""
        started: Future[int] = Future()
        self._thread = threading.Thread(target=self._run, args=(started,), name="live-gate",
                                        daemon=True)
        self._thread.start()
        self.port = started.result(timeout=30)

    def stop(self, timeout_s: float = 5.0) -> None:
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop already ended
            loop.call_soon_threadsafe(self._shutdown)
        thread.join(timeout_s)
        if thread.is_alive():
            log.warning("live view: the gate's thread did not stop within %.0f s", timeout_s)
        self._loop = self._thread = None

    def _run(self, started: Future[int]) -> None:
        loop = self._loop = asyncio.new_event_loop()
        try:
            self._stopping = asyncio.Event()
            try:
                self._server = loop.run_until_complete(asyncio.start_server(
                    self._serve, self.bind, self.requested_port, limit=CHUNK_BYTES))
            except BaseException as err:
                started.set_exception(err)
                return
            started.set_result(int(self._server.sockets[0].getsockname()[1]))
            loop.run_until_complete(self._stopping.wait())
            self._server.close()
            # The viewers' relays end once the SDK's server (stopped first) has said
            # goodbye through them; what is left after a moment is cut.
            loop.run_until_complete(self._finish_viewers(STOP_GRACE_S))
        finally:
            loop.close()

    async def _finish_viewers(self, grace_s: float) -> None:
        if self._tasks:
            await asyncio.wait(set(self._tasks), timeout=grace_s)
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.wait(set(self._tasks), timeout=grace_s)

    def _shutdown(self) -> None:
        self._stopping.set()

    # ------------------------------------------------------------------ one viewer

    def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.get_running_loop().create_task(self._viewer(reader, writer),
                                                      name="live-gate-viewer")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _viewer(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = _peer(writer)
        upstream: asyncio.StreamWriter | None = None
        try:
            answer = await self._handshake(reader, writer, peer)
            if answer is None:
                return
            up_reader, upstream, response, name = answer
            writer.write(response)
            await writer.drain()
            self.accepted += 1
            self.clients += 1
            log.info("live view: viewer %s connected (%s)", peer, name)
            try:
                await _relay(reader, writer, up_reader, upstream)
            finally:
                self.clients -= 1
                log.info("live view: viewer %s left", peer)
        except (ConnectionError, TimeoutError, asyncio.IncompleteReadError):
            pass  # a viewer that went away; the SDK sees its side close too
        except Exception as err:  # supervision point: one viewer must not stop the gate
            log.warning("live view: viewer %s: %s: %s", peer, type(err).__name__, err)
        finally:
            for w in (upstream, writer):
                if w is not None:
                    w.close()

    async def _handshake(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: str,
    ) -> tuple[asyncio.StreamReader, asyncio.StreamWriter, bytes, str] | None:
        """Read the viewer's upgrade request and get the SDK's answer to it, or refuse.

        Returns the SDK's stream, the answer for the viewer and the name it is in.
        """
        def refuse(kind: str, reply: bytes, why: str) -> None:
            writer.write(reply)
            self._refused(kind, peer, why)

        raw: bytes | None = None
        try:
            async with asyncio.timeout(HANDSHAKE_TIMEOUT_S):
                raw = await reader.readuntil(b"\r\n\r\n")
        except asyncio.LimitOverrunError:
            pass  # over the reader's limit: refused as too large, below
        if raw is None or len(raw) > MAX_HEAD_BYTES:
            refuse("head too large", refusal("431 Request Header Fields Too Large",
                   f"riverine live view: request head over {MAX_HEAD_BYTES} bytes"),
                   f"a request head over {MAX_HEAD_BYTES} bytes")
            return None
        try:
            req = Head.parse(raw)
        except ValueError as err:
            refuse("bad request", refusal("400 Bad Request", f"riverine live view: {err}"),
                   f"a malformed request ({err})")
            return None
        if "websocket" not in [t.lower() for t in req.tokens("Upgrade")]:
            refuse("not websocket", refusal(
                "426 Upgrade Required",
                "riverine live view: this port speaks the Foxglove WebSocket protocol; "
                "open it in Foxglove or Lichtblick (Open connection, Foxglove WebSocket, "
                "ws://...), not in a browser tab",
                (("Upgrade", "websocket"),)),
                f"a plain HTTP request ({req.first[:60]!r}), not a WebSocket upgrade")
            return None
        offered = req.tokens("Sec-WebSocket-Protocol")
        chosen = choose(offered)
        if chosen is None:
            listed = ", ".join(offered) if offered else "none"
            refuse(f"offered {listed}", refusal(
                "400 Bad Request",
                f"riverine live view: this server speaks the Foxglove WebSocket protocol as "
                f"{' or '.join(ACCEPTED[:2])} (Sec-WebSocket-Protocol); the client offered: "
                f"{listed}"),
                f"a client offering WebSocket subprotocol(s) {listed} (this server speaks "
                f"{', '.join(ACCEPTED)})")
            return None
        if self.clients >= MAX_CLIENTS:
            refuse("too many", refusal("503 Service Unavailable",
                   f"riverine live view: {MAX_CLIENTS} viewers already connected"),
                   f"a viewer over the limit of {MAX_CLIENTS}")
            return None
        client_name, sdk_name = chosen
        try:
            async with asyncio.timeout(HANDSHAKE_TIMEOUT_S):
                up_reader, upstream = await asyncio.open_connection(
                    "127.0.0.1", self.upstream_port, limit=CHUNK_BYTES)
                upstream.write(req.replace("Sec-WebSocket-Protocol", sdk_name).to_bytes())
                await upstream.drain()
                raw_answer = await up_reader.readuntil(b"\r\n\r\n")
        except (OSError, TimeoutError, asyncio.IncompleteReadError,
                asyncio.LimitOverrunError) as err:
            refuse("sdk unreachable", refusal("503 Service Unavailable",
                   "riverine live view: its server is not answering"),
                   f"a viewer: the SDK's server did not answer ({type(err).__name__}: {err})")
            return None
        answer = Head.parse(raw_answer)
        switched = answer.first.split(" ")[1:2] == ["101"]
        if not switched or answer.tokens("Sec-WebSocket-Protocol") != [sdk_name]:
            upstream.close()
            # The SDK's own refusal as it gave it; never a 101 in a name not asked for.
            writer.write(refusal("502 Bad Gateway", "riverine live view: its server answered "
                                 f"{answer.first!r}") if switched else raw_answer)
            self._refused(f"sdk said {answer.first}", peer,
                          f"a viewer the SDK refused ({answer.first!r} to {sdk_name})")
            return None
        response = answer.replace("Sec-WebSocket-Protocol", client_name).to_bytes()
        return up_reader, upstream, response, client_name

    def _refused(self, kind: str, peer: str, why: str) -> None:
        self.refused += 1
        if kind in self._logged:
            log.debug("live view: refused %s from %s", why, peer)
            return
        if len(self._logged) < MAX_LOGGED_KINDS:
            self._logged.add(kind)
        log.warning("live view: refused %s from %s (logged once; `riverine status --json` "
                    "counts refusals under live.refused)", why, peer)


async def _relay(c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter,
                 u_reader: asyncio.StreamReader, u_writer: asyncio.StreamWriter) -> None:
    """Copy bytes both ways until either side closes; then close both."""
    loop = asyncio.get_running_loop()
    up = loop.create_task(_pipe(c_reader, u_writer), name="live-gate-up")
    down = loop.create_task(_pipe(u_reader, c_writer), name="live-gate-down")
    try:
        done, pending = await asyncio.wait({up, down}, return_when=asyncio.FIRST_COMPLETED)
        # One side said goodbye: give the other a moment to finish the close handshake.
        if pending:
            _done2, pending = await asyncio.wait(pending, timeout=2.0)
    finally:
        for task in (up, down):
            task.cancel()
        await asyncio.gather(up, down, return_exceptions=True)


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(CHUNK_BYTES):
            dst.write(data)
            await dst.drain()  # backpressure: no more reads while the peer is behind
        if dst.can_write_eof():
            dst.write_eof()
    except (ConnectionError, OSError):
        pass


def _peer(writer: asyncio.StreamWriter) -> str:
    name = writer.get_extra_info("peername")
    return f"{name[0]}:{name[1]}" if isinstance(name, tuple) else str(name)

