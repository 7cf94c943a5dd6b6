"""Where the simulated serial devices write: a pty behind a stable path, or a real port.

A pty's slave name (``/dev/pts/N``) changes every time one is created, but a real
USB adapter comes back at the same path after it is unplugged. :class:`PtyDevice`
therefore publishes the slave as a symlink at a fixed path, removes the link on
hang-up (the device is gone) and re-creates it, pointing at a new pty, when the
device re-appears.

Nothing reads the slave side until a client opens it, so the simulator keeps the
slave open itself (the pty would otherwise report EIO) and, like a UART's FIFO,
flushes what is waiting there once more than :data:`STALE_BYTES` pile up.
"""

from __future__ import annotations

import fcntl
import logging
import os
import struct
import termios
import tty
from pathlib import Path
from typing import Any, Protocol

from onboard.sim.errors import SimConfigError

log = logging.getLogger(__name__)

#: Unread bytes in the pty after which old data is discarded (about 4 s at 4800 baud).
STALE_BYTES = 2048


class Device(Protocol):
    path: str
    bytes_written: int
    bytes_dropped: int

    @property
    def present(self) -> bool: ...

    def write(self, data: bytes) -> None: ...

    def hangup(self) -> None: ...

    def plug(self) -> None: ...

    def close(self) -> None: ...


class PtyDevice:
    """A pseudo-terminal published at ``path`` (a symlink to the slave)."""

    def __init__(self, path: str | Path, baud: int = 4800, *, stale_bytes: int = STALE_BYTES) -> None:
        self.path = str(path)
        self.baud = baud
        self.stale_bytes = stale_bytes
        self.master: int | None = None
        self.slave: int | None = None
        self.slave_name = ""
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.hangups = 0
        p = Path(self.path)
        if p.exists() and not p.is_symlink():
            raise SimConfigError(f"{self.path}: exists and is not a symlink; refusing to replace it")
        self.plug()

    @property
    def present(self) -> bool:
        return self.master is not None

    def plug(self) -> None:
        if self.master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        # Advertise the line speed (a pty ignores it; readers that check see the truth).
        attrs = termios.tcgetattr(slave)
        speed = getattr(termios, f"B{self.baud}", None)
        if speed is not None:
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        self.slave_name = os.ttyname(slave)
        tmp = f"{self.path}.tmp{os.getpid()}"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.path)  # atomic: a reader never sees a half-made link

    def hangup(self) -> None:
        """The device is unplugged: readers get EIO/HUP and the path disappears."""
        if self.master is None:
            return
        self.hangups += 1
        try:
            if os.path.islink(self.path):
                os.unlink(self.path)
        finally:
            for fd in (self.master, self.slave):
                if fd is not None:
                    os.close(fd)
            self.master = self.slave = None

    def unread(self) -> int:
        """Bytes written and not yet read by whoever has the slave open."""
        if self.slave is None:
            return 0
        try:
            return int(struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0])
        except OSError:
            return 0

    def reader_speed(self) -> int | None:
        """The line speed the reader set (termios ``B…`` constant; a pty shares one set)."""
        if self.slave is None:
            return None
        try:
            return int(termios.tcgetattr(self.slave)[4])
        except termios.error:
            return None

    def write(self, data: bytes) -> None:
        if self.master is None or self.slave is None:
            self.bytes_dropped += len(data)
            return
        try:
            queued = struct.unpack("i", fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0"))[0]
            if queued > self.stale_bytes:
                termios.tcflush(self.slave, termios.TCIFLUSH)
                self.bytes_dropped += queued
            n = os.write(self.master, data)
            self.bytes_written += n
            self.bytes_dropped += len(data) - n
        except BlockingIOError:
            self.bytes_dropped += len(data)
        except OSError as err:
            log.debug("%s: write failed: %s", self.path, err)
            self.bytes_dropped += len(data)

    def close(self) -> None:
        self.hangup()


class SerialDevice:
    """A real serial port (or any pyserial URL) the simulator writes to."""

    def __init__(self, url: str, baud: int) -> None:
        self.path = url
        self.baud = baud
        self.port: Any = None
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.plug()

    @property
    def present(self) -> bool:
        return self.port is not None

    def plug(self) -> None:
        if self.port is not None:
            return
        import serial  # pyserial: only needed when a real port is named

        try:
            self.port = serial.serial_for_url(self.path, baudrate=self.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, ValueError) as err:
            raise SimConfigError(f"{self.path}: cannot open serial port: {err}") from err

    def hangup(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def write(self, data: bytes) -> None:
        if self.port is None:
            self.bytes_dropped += len(data)
            return
        try:
            n = self.port.write(data) or 0
            self.bytes_written += n
            self.bytes_dropped += len(data) - n
        except Exception as err:  # pyserial raises several unrelated types
            log.debug("%s: write failed: %s: %s", self.path, type(err).__name__, err)
            self.bytes_dropped += len(data)

    def close(self) -> None:
        self.hangup()


def open_device(spec: str, baud: int) -> PtyDevice | SerialDevice:
    """A path (or ``pty:PATH``) makes a pty published there; a URL or a tty opens it."""
    if spec.startswith("pty:"):
        return PtyDevice(spec[4:], baud)
    if "://" in spec or (os.path.exists(spec) and not os.path.islink(spec)):
        return SerialDevice(spec, baud)
    return PtyDevice(spec, baud)
