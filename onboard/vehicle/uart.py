"""The autopilot's UART, owned by one reader thread and handed to MAVSDK over loopback.

Why: MAVSDK 4.1 opens a serial port with ``VMIN=0``/``VTIME=0`` and reads it through
Asio's reactor. On Linux's tty line discipline (a pty and a real UART such as the Pi's
``/dev/ttyAMA0`` alike) a non-blocking ``read()`` with ``VMIN=0, VTIME=0`` returns 0
bytes instead of ``EAGAIN``; Asio takes that as end-of-file, MAVSDK re-arms at once
(``serial_connection.cpp``, "tolerate transient EOF", #2874) and the reactor spins:
measured 12,000 ``read``+``epoll_wait`` pairs a second and 50-100 % of a core with
nothing on the line. Over ``tcpout://`` the same MAVSDK idles at 0.05 %.

So when ``vehicle.url`` is ``serial://DEVICE:BAUD`` the link opens the device itself
(:class:`UartRelay`): raw 8N1 at the configured baud, ``poll()``-driven blocking reads
in a thread (woken only by bytes or a 250 ms tick), and one loopback TCP listener on
``127.0.0.1`` (a free port) that MAVSDK reaches with ``tcpout://``. Bytes are relayed
unchanged both ways; nothing is parsed beyond framing. There is still one owner of the
UART (this process), one client (a new MAVSDK connection replaces the old one), and
the operator's radio / RC path on the autopilot is untouched.

A serial line has no connection to close, so the relay names what it sees
(:attr:`UartRelay.state`): ``uart-up`` (MAVLink frames arriving), ``uart-gone`` (the
device cannot be opened or reads fail: unplugged, a pty closed), ``uart-silent`` (open,
no bytes for ``silent_after_s``: a pulled cable on a fixed UART, an autopilot off) and
``uart-not-mavlink`` (bytes, but not MAVLink frames: a wrong baud rate or the wrong
port) and ``uart-busy`` (another process holds the device's lock: the relay takes
``flock(LOCK_EX)``, as pyserial's ``exclusive`` does). It re-opens the device every ``reopen_s`` while it is gone, so the link comes
back by itself when the cable does.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import select
import socket
import termios
import threading
import time
from dataclasses import dataclass

log = logging.getLogger(__name__)

#: The relay's states (``LinkState.state`` on a serial link).
UP, GONE, SILENT, NOT_MAVLINK, BUSY, OPENING, STOPPED = (
    "uart-up", "uart-gone", "uart-silent", "uart-not-mavlink", "uart-busy", "uart-opening",
    "relay-stopped")
BAD_STATES = (GONE, SILENT, NOT_MAVLINK, BUSY, STOPPED)

#: How far back the framing verdict looks (seconds), and how many bytes it needs.
WINDOW_S = 1.0
MIN_VERDICT_BYTES = 64

_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD


class _Busy(Exception):
    """The device is locked by another process."""


def parse_serial_url(url: str) -> tuple[str, int]:
    """``serial:///dev/ttyAMA0:921600`` -> (``/dev/ttyAMA0``, 921600); 57600 if no baud."""
    rest = url.split("://", 1)[1]
    path, sep, baud = rest.rpartition(":")
    if sep and baud.isdigit():
        return path, int(baud)
    return rest, 57600


def _termios_speed(baud: int) -> int:
    speed = getattr(termios, f"B{baud}", None)
    if speed is None:
        raise ValueError(f"baud rate {baud} is not one termios knows")
    return int(speed)


class FrameCounter:
    """Counts bytes that sit in back-to-back MAVLink frames (v1 or v2), without CRCs.

    A frame counts when the next frame's start byte (or the end of what has arrived)
    falls exactly where its header says it ends. Noise from a wrong baud rate hardly
    ever chains like that (a start byte has two values in 256); a real link does
    nothing else.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.framed = 0
        self.junk = 0

    def feed(self, data: bytes) -> tuple[int, int]:
        """Add ``data``; returns (framed, junk) bytes decided by it."""
        f0, j0 = self.framed, self.junk
        buf = self._buf
        buf += data
        i = 0
        n = len(buf)
        while i < n:
            b = buf[i]
            if b not in (_MAGIC_V1, _MAGIC_V2):
                i += 1
                self.junk += 1
                continue
            if b == _MAGIC_V2:
                if i + 3 > n:
                    break
                size = 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
            else:
                if i + 2 > n:
                    break
                size = 8 + buf[i + 1]
            end = i + size
            if end + 1 > n:
                break  # wait for the next frame's first byte to confirm this one
            if buf[end] in (_MAGIC_V1, _MAGIC_V2):
                self.framed += size
                i = end
            else:
                self.junk += 1
                i += 1
        del buf[:i]
        if len(buf) > 600:  # longer than any frame: not MAVLink
            self.junk += len(buf) - 300
            del buf[:-300]
        return self.framed - f0, self.junk - j0


@dataclass
class RelayStats:
    bytes_in: int = 0
    bytes_out: int = 0
    framed_bytes: int = 0
    junk_bytes: int = 0
    opens: int = 0
    clients: int = 0
    dropped_to_client: int = 0


class UartRelay:
    """Own ``device`` at ``baud``; serve its bytes to one loopback TCP client."""

    def __init__(self, device: str, baud: int, *, silent_after_s: float = 2.0,
                 reopen_s: float = 0.5) -> None:
        self.device = device
        self.baud = baud
        self._speed = _termios_speed(baud)
        self.silent_after_s = silent_after_s
        self.reopen_s = reopen_s
        self.stats = RelayStats()
        self.state = OPENING
        self.detail = f"opening {device}"
        self.changed_mono_ns = time.monotonic_ns()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._fd: int | None = None
        self._client: socket.socket | None = None
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._window: list[tuple[float, int, int]] = []  # (t, framed, junk)
        self._last_byte = 0.0
        self.port = 0

    @property
    def url(self) -> str:
        """What MAVSDK connects to."""
        return f"tcpout://127.0.0.1:{self.port}"

    def start(self) -> UartRelay:
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind(("127.0.0.1", 0))
        ls.listen(1)
        ls.settimeout(0.25)
        self._listener = ls
        self.port = int(ls.getsockname()[1])
        for target, name in ((self._uart_loop, "uart-rx"), (self._accept_loop, "uart-tx")):
            t = threading.Thread(target=target, name=f"{name}:{self.device}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        with self._lock:
            for s in (self._client, self._listener):
                if s is not None:
                    s.close()
            self._client = self._listener = None
            self._close_fd()
        self._set(STOPPED, "the UART relay is stopped")

    @property
    def alive(self) -> bool:
        return bool(self._threads) and all(t.is_alive() for t in self._threads)

    def status(self) -> tuple[str, str]:
        """(state, detail), with a dead relay thread named as such."""
        if not self._stop.is_set() and self._threads and not self.alive:
            return STOPPED, f"the UART relay for {self.device} died"
        return self.state, self.detail

    # -- state ------------------------------------------------------------------------

    def _set(self, state: str, detail: str) -> None:
        if state != self.state:
            log.log(logging.INFO if state == UP else logging.WARNING, "%s: %s", self.device, detail)
            self.changed_mono_ns = time.monotonic_ns()
        self.state, self.detail = state, detail

    def _judge(self, now: float) -> None:
        w = self._window
        while w and w[0][0] < now - WINDOW_S:
            w.pop(0)
        framed = sum(f for _, f, _ in w)
        junk = sum(j for _, _, j in w)
        if self._last_byte and now - self._last_byte >= self.silent_after_s:
            self._set(SILENT, f"no bytes from {self.device} for {self.silent_after_s:g} s "
                              "(cable, or the autopilot's power?)")
        elif framed and framed >= junk:
            self._set(UP, f"MAVLink on {self.device} at {self.baud} baud")
        elif framed + junk >= MIN_VERDICT_BYTES and framed * 10 < junk:
            self._set(NOT_MAVLINK, f"bytes on {self.device} but no MAVLink: wrong baud rate "
                                   f"(set {self.baud}) or not the autopilot's port?")
        elif not self._last_byte and self.state in (OPENING, UP):
            pass  # just opened: give the autopilot its silent_after_s

    # -- the device ---------------------------------------------------------------------

    def _open(self) -> int:
        fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            # One owner: an advisory lock, as pyserial's exclusive=True and other
            # MAVLink routers take it; a second daemon on the same UART is told so.
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise _Busy(self.device) from None
        try:
            a = termios.tcgetattr(fd)
            a[0] = 0  # iflag: no translation, no flow control
            a[1] = 0  # oflag
            a[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            a[3] = 0  # lflag: raw
            a[4] = a[5] = self._speed
            a[6][termios.VMIN] = 1  # a read waits for a byte (poll decides when)
            a[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, a)
            termios.tcflush(fd, termios.TCIFLUSH)
        except (OSError, termios.error):
            os.close(fd)
            raise
        return fd

    def _close_fd(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def _uart_loop(self) -> None:
        while not self._stop.is_set():
            try:
                fd = self._open()
            except _Busy:
                self._set(BUSY, f"{self.device} is held by another process (a second daemon, "
                                "a MAVLink router, a serial console?)")
                self._stop.wait(self.reopen_s)
                continue
            except (OSError, termios.error) as err:
                reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
                self._set(GONE, f"{self.device} cannot be opened ({reason}): unplugged?")
                self._stop.wait(self.reopen_s)
                continue
            with self._lock:
                self._fd = fd
            self.stats.opens += 1
            now = time.monotonic()
            self._last_byte = now  # silence is counted from the open
            self._window.clear()
            if self.state == GONE:
                self._set(OPENING, f"{self.device} is back; waiting for MAVLink")
            self._read(fd)
            with self._lock:
                self._close_fd()

    def _read(self, fd: int) -> None:
        counter = FrameCounter()
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLERR | select.POLLHUP)
        while not self._stop.is_set():
            events = poller.poll(250)
            now = time.monotonic()
            if events:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    data = None
                except OSError as err:
                    self._set(GONE, f"{self.device} went away ({err.strerror or err})")
                    return
                if data == b"":
                    self._set(GONE, f"{self.device} hung up")
                    return
                if data:
                    self._last_byte = now
                    self.stats.bytes_in += len(data)
                    f, j = counter.feed(data)
                    self.stats.framed_bytes += f
                    self.stats.junk_bytes += j
                    self._window.append((now, f, j))
                    self._to_client(data)
                elif events[0][1] & (select.POLLHUP | select.POLLERR):
                    self._set(GONE, f"{self.device} hung up")
                    return
            self._judge(now)

    def _to_client(self, data: bytes) -> None:
        c = self._client
        if c is None:
            return
        try:
            c.sendall(data)
        except OSError:
            self.stats.dropped_to_client += len(data)

    # -- the loopback client (MAVSDK) ---------------------------------------------------

    def _accept_loop(self) -> None:
        assert self._listener is not None
        ls = self._listener
        while not self._stop.is_set():
            try:
                conn, _ = ls.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(1.0)  # a stuck MAVSDK loses bytes, never stalls the reader
            with self._lock:
                old, self._client = self._client, conn
            if old is not None:
                # One client: a reconnected MAVSDK replaces the old connection (shut
                # down, so its reader thread's recv returns at once).
                with contextlib.suppress(OSError):
                    old.shutdown(socket.SHUT_RDWR)
                old.close()
            self.stats.clients += 1
            threading.Thread(target=self._from_client, args=(conn,), daemon=True,
                             name=f"uart-client:{self.device}").start()

    def _from_client(self, conn: socket.socket) -> None:
        """What MAVSDK sends goes to the UART, until it disconnects or another replaces it."""
        conn_r = conn.dup()
        try:
            conn_r.settimeout(0.25)
            while not self._stop.is_set():
                try:
                    data = conn_r.recv(4096)
                except TimeoutError:
                    if self._client is not conn:
                        return
                    continue
                except OSError:
                    return
                if not data:
                    return
                self._write_uart(data)
        finally:
            conn_r.close()
            with self._lock:
                if self._client is conn:
                    self._client = None
                    conn.close()

    def _write_uart(self, data: bytes) -> None:
        with self._lock:
            fd = self._fd
            if fd is None:
                return  # the line is gone: what MAVSDK says is lost, as on a pulled cable
            view = memoryview(data)
            deadline = time.monotonic() + 0.5
            while view:
                try:
                    n = os.write(fd, view)
                    self.stats.bytes_out += n
                    view = view[n:]
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        return
                    select.select([], [fd], [], 0.05)
                except OSError as err:
                    if err.errno not in (errno.EIO, errno.ENXIO, errno.EBADF, errno.ENODEV):
                        log.debug("%s: write failed: %s", self.device, err)
                    return
