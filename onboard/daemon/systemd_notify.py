"""sd_notify for the daemon: READY, WATCHDOG and STATUS to systemd.

Does nothing when not started by systemd (no ``$NOTIFY_SOCKET``) and never raises:
a notification that cannot be sent is logged once at WARNING and then at DEBUG,
because the daemon's job is the boat, not systemd.

- ``READY=1`` once the devices are open (``Type=notify``: ``systemctl start``
  returns then, and dependants start).
- ``WATCHDOG=1`` every half of ``$WATCHDOG_USEC``, and only after the caller's
  health check passed (``watchdog_ping`` is called by the daemon's health task);
  a hung event loop or a failed check stops the pings and systemd restarts us.
- ``STATUS=<sentence>`` for ``systemctl status riverine``.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Sends notifications to ``$NOTIFY_SOCKET`` (path or ``@abstract``)."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._address: str | bytes | None = None
        if addr.startswith("@"):
            self._address = b"\0" + addr[1:].encode()
        elif addr.startswith("/"):
            self._address = addr
        self.watchdog_interval_s = self._watchdog_interval(env)
        self._failed_once = False
        self.sent = 0

    @staticmethod
    def _watchdog_interval(env: Mapping[str, str]) -> float | None:
        """Half of ``$WATCHDOG_USEC`` in seconds, if the watchdog is meant for us."""
        try:
            usec = int(env.get("WATCHDOG_USEC", ""))
        except ValueError:
            return None
        if usec <= 0:
            return None
        pid = env.get("WATCHDOG_PID")
        if pid and pid != str(os.getpid()):
            return None
        return usec / 2e6

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, *lines: str) -> bool:
        """Send ``lines`` as one datagram; False if off systemd or it failed."""
        if self._address is None:
            return False
        payload = "\n".join(lines).encode("utf-8", "replace")
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                # Never block the event loop: if systemd's queue is full, drop this one.
                sock.sendto(payload, socket.MSG_DONTWAIT, self._address)
        except OSError as err:
            level = logging.DEBUG if self._failed_once else logging.WARNING
            self._failed_once = True
            log.log(level, "sd_notify to %r failed: %s: %s", self._address,
                    type(err).__name__, err)
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> bool:
        return self.notify("READY=1", f"STATUS={_sentence(status)}")

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={_sentence(status)}")

    def watchdog_ping(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str) -> bool:
        return self.notify("STOPPING=1", f"STATUS={_sentence(status)}")


def _sentence(text: str) -> str:
    # One line: a newline would start another assignment in the datagram.
    return " ".join(text.split())[:400]
