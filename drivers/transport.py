"""Transport adapter: a pyserial port opened by URL, read by one thread.

Why a reader thread feeding a bounded queue, and not an asyncio serial adapter:

- ``pyserial-asyncio`` registers the port's file descriptor with the event loop.
  That works for a tty or a pty, but not for every URL ``serial_for_url``
  understands: ``loop://`` has no descriptor, ``rfc2217://`` runs its own
  thread, ``socket://`` would need a different code path. A thread calling the
  blocking ``read()`` works the same on all of them, which is the point of
  opening ports by URL. It would also be a new dependency.
- The arrival time is taken in the thread the moment ``read()`` returns, so a
  busy event loop (MCAP flush, MAVLink burst) delays the *delivery* of a sample
  but not its *timestamp*. At 10 Hz and a few hundred bytes a second the thread
  costs nothing measurable, and reads with a 0.1 s timeout so it stops promptly.

The thread frames and decodes (the pure :class:`~drivers.nmea.NmeaDecoder`) and
hands verified sentences, each stamped with ``t_mono_ns`` (``time.monotonic_ns``)
and ``t_utc_ns`` (``time.time_ns``), to the loop through :class:`Inbox`: a
bounded deque, drop-oldest on overflow, counted in ``Inbox.dropped``.
Counters in the decoder are written only by the thread and read by the loop
(integer reads are atomic under the GIL; a snapshot may be one chunk old).
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from drivers.errors import DeviceTimeoutError, DriverRuntimeError
from drivers.nmea import NmeaDecoder, Sentence

log = logging.getLogger(__name__)

#: How long one blocking ``read()`` may wait before the thread checks for stop.
READ_TIMEOUT_S = 0.1


@dataclass(frozen=True, slots=True)
class Received:
    """A verified sentence with its arrival times (taken in the reader thread)."""

    sentence: Sentence
    t_mono_ns: int
    t_utc_ns: int


class PortLost(DriverRuntimeError):
    """The port stopped working (unplugged, closed by the peer, I/O error)."""


def open_port(url: str, baudrate: int) -> Any:
    """Open ``url`` with pyserial's ``serial_for_url`` (blocking; run it in a thread).

    Raises :class:`DriverRuntimeError` naming the URL, chained to pyserial's error.
    """
    import serial  # pyserial; imported here so the CLI starts without it

    try:
        # exclusive: a second reader (``riverine sensors`` while the daemon runs)
        # would steal half the bytes of every sentence; it gets a clear open
        # error instead ("Could not exclusively lock port").
        return serial.serial_for_url(
            url, baudrate=baudrate, timeout=READ_TIMEOUT_S, exclusive=True
        )
    except (serial.SerialException, OSError, ValueError) as err:
        raise DriverRuntimeError(f"cannot open serial port {url!r} at {baudrate} baud: {err}") from err


async def open_port_async(url: str, baudrate: int, timeout_s: float) -> Any:
    """:func:`open_port` in a worker thread, with a deadline.

    If the deadline passes, the port that opens late is closed when it does.
    """
    loop = asyncio.get_running_loop()
    fut = loop.run_in_executor(None, open_port, url, baudrate)

    def _close_late(f: asyncio.Future[Any]) -> None:
        if not f.cancelled() and f.exception() is None:
            f.result().close()

    try:
        async with asyncio.timeout(timeout_s):
            return await asyncio.shield(fut)
    except TimeoutError as err:
        fut.add_done_callback(_close_late)
        raise DeviceTimeoutError(f"timeout opening serial port {url!r} after {timeout_s}s") from err
    except asyncio.CancelledError:
        fut.add_done_callback(_close_late)  # the session is closing: do not leak the port
        raise


class Inbox:
    """Thread → event loop hand-off: bounded deque, one wake-up per burst."""

    def __init__(self, loop: asyncio.AbstractEventLoop, maxlen: int) -> None:
        self._loop = loop
        self._items: collections.deque[Received] = collections.deque()
        self._maxlen = maxlen
        self._lock = threading.Lock()
        self._wake_pending = False
        self._event = asyncio.Event()
        self._closed_error: BaseException | None = None
        self._closed = False
        self.dropped = 0

    def put(self, items: list[Received]) -> None:
        """Called from the reader thread."""
        with self._lock:
            self._items.extend(items)
            while len(self._items) > self._maxlen:
                self._items.popleft()
                self.dropped += 1
            if self._wake_pending:
                return
            self._wake_pending = True
        self._call_in_loop(self._wake)

    def close(self, error: BaseException | None) -> None:
        """Called from the reader thread when it ends."""
        with self._lock:
            self._closed = True
            self._closed_error = error
            self._wake_pending = True
        self._call_in_loop(self._wake)

    def _call_in_loop(self, fn: Any) -> None:
        try:
            self._loop.call_soon_threadsafe(fn)
        except RuntimeError:  # the loop is closed: nobody is waiting any more
            pass

    def _wake(self) -> None:
        with self._lock:
            self._wake_pending = False
        self._event.set()

    async def get(self, timeout_s: float) -> list[Received]:
        """Everything queued, waiting at most ``timeout_s``; ``[]`` if nothing came.

        Raises :class:`PortLost` once the thread has ended and the queue is empty.
        """
        with self._lock:
            if not self._items and not self._closed:
                self._event.clear()
        if not self._items and not self._closed:
            try:
                async with asyncio.timeout(timeout_s):
                    await self._event.wait()
            except TimeoutError:
                return []
        with self._lock:
            items = list(self._items)
            self._items.clear()
            closed, error = self._closed, self._closed_error
        if items:
            return items
        if closed:
            raise PortLost(f"serial port lost: {error}" if error else "serial port closed")
        return []


class PortReader:
    """Owns one open port and the thread that reads it."""

    def __init__(
        self,
        port: Any,
        url: str,
        decoder: NmeaDecoder,
        loop: asyncio.AbstractEventLoop,
        queue_size: int = 256,
    ) -> None:
        self.url = url
        self.inbox = Inbox(loop, queue_size)
        self.bytes_received = 0
        #: Monotonic time of the last chunk of bytes of any kind (0 before any).
        self.last_bytes_mono_ns = 0
        self._port = port
        self._decoder = decoder
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"riverine-serial[{url}]", daemon=True
        )
        self._thread.start()

    def _run(self) -> None:
        port, decoder, inbox = self._port, self._decoder, self.inbox
        error: BaseException | None = None
        monotonic_ns, time_ns = time.monotonic_ns, time.time_ns
        try:
            while not self._stop.is_set():
                waiting = port.in_waiting
                data = port.read(waiting if waiting > 0 else 1)
                if not data:
                    continue
                t_mono_ns, t_utc_ns = monotonic_ns(), time_ns()
                self.bytes_received += len(data)
                self.last_bytes_mono_ns = t_mono_ns
                sentences = decoder.feed(data)
                if sentences:
                    inbox.put([Received(s, t_mono_ns, t_utc_ns) for s in sentences])
        except Exception as err:  # supervision point: any pyserial/OS failure ends the port
            if not self._stop.is_set():
                log.debug("reader for %s ended: %s: %s", self.url, type(err).__name__, err)
                error = err
        finally:
            decoder.reset()
            try:
                port.close()
            except Exception as err:  # closing a vanished device may fail too; log, go on
                log.debug("closing %s: %s: %s", self.url, type(err).__name__, err)
            inbox.close(error)

    async def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the port, waiting at most ``timeout_s``."""
        self._stop.set()
        cancel = getattr(self._port, "cancel_read", None)
        if cancel is not None:
            try:
                cancel()
            except Exception as err:  # not every URL handler implements it; the timeout bounds the wait
                log.debug("cancel_read on %s: %s", self.url, err)
        await asyncio.to_thread(self._thread.join, timeout_s)
        if self._thread.is_alive():
            log.warning("reader thread for %s did not stop within %ss", self.url, timeout_s)
