"""A live view of the survey in Foxglove: the recorder's channels over the
Foxglove WebSocket protocol, offered as ``foxglove.websocket.v1`` (Lichtblick, the
npm ``@foxglove/ws-protocol`` client, Foxglove Studio) or ``foxglove.sdk.v1``
(current Foxglove): the same protocol under two names.

The official ``foxglove-sdk`` serves them: its server runs in native threads, so
the daemon's event loop only hands each message over (a JSON encoding and a copy,
skipped while nobody subscribes). The SDK answers only to ``foxglove.sdk.v1``, so it
listens on a loopback port of its own behind :mod:`onboard.daemon.live_gate`, which
owns the crew's port, takes either name and relays the bytes. The topics, schemas
and ``log_time`` are the MCAP log's (``onboard/recorder/schemas.py``), so one Foxglove
layout (``docs/foxglove-layout.json``) opens both live and on a log. Messages go out
as the recorder makes them, before the file's reorder window: a sounding can arrive
up to a fix interval after a newer fix, which Foxglove's panels take in their
stride.

Off by default (``[live] enabled``); bound to 127.0.0.1 so the crew reaches it
through ``ssh -L 8765:localhost:8765 pi@boat``. A client that subscribes gets the
latest message of the latched topics (the plan, the track, the vehicle state) at
once, not only at their next change. Never raises into the recorder: a failed
send is logged once per topic.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import TYPE_CHECKING, Any

from onboard.common.config import LiveConfig
from onboard.common.errors import OnboardError
from onboard.daemon.live_gate import LiveGate
from onboard.daemon.live_layout import foxglove_layout
from onboard.recorder import schemas

if TYPE_CHECKING:
    import foxglove
    from foxglove.websocket import ChannelView, Client, ServerListener

log = logging.getLogger(__name__)

#: Topics whose latest message a new subscriber gets at once (``Topic.latched``).
def _latched(topic: str) -> bool:
    t = schemas.TOPICS.all().get(topic)
    return t is not None and t.latched


class LiveViewError(OnboardError):
    """The live view could not start (port in use, SDK missing)."""


class LiveView:
    """The Foxglove WebSocket server and one channel per recorder topic."""

    def __init__(self, cfg: LiveConfig, name: str = "riverine") -> None:
        self.cfg = cfg
        self.name = name
        self._server: Any = None
        self._gate: LiveGate | None = None
        self._context: Any = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._lock = threading.Lock()  # _latest is read from the SDK's thread
        self._failed: set[str] = set()
        self.sent = 0

    @property
    def port(self) -> int:
        """The crew's port (the gate's), 0 when not serving."""
        return self._gate.port if self._gate is not None else 0

    @property
    def refused(self) -> int:
        """Connections refused at the handshake since start (neither name offered, plain HTTP)."""
        return self._gate.refused if self._gate is not None else 0

    @property
    def clients(self) -> int:
        """Viewers connected now."""
        return self._gate.clients if self._gate is not None else 0

    def start(self) -> None:
        """Start serving; raises :class:`LiveViewError` if it cannot."""
        try:
            import foxglove  # imported here: off by default, and the SDK costs ~13 MB
            from foxglove import Channel, Context, Schema
        except ImportError as err:
            raise LiveViewError(f"live.enabled: the foxglove-sdk package is missing ({err})") from err
        ctx = self._context = Context()  # kept: the channels live as long as their context
        for topic in schemas.TOPICS:
            self._channels[topic] = Channel(
                topic, message_encoding=schemas.MESSAGE_ENCODING, context=ctx,
                schema=Schema(name=schemas.schema_name(topic), encoding=schemas.SCHEMA_ENCODING,
                              data=schemas.schema_bytes(topic)))
        try:
            # The SDK on a loopback port of its own: only the gate talks to it.
            self._server = foxglove.start_server(
                name=self.name, host="127.0.0.1", port=0, context=ctx,
                server_listener=_listener(self))
        except Exception as err:  # the SDK raises its own error types
            raise LiveViewError(
                f"live: cannot start the SDK's server on 127.0.0.1: {type(err).__name__}: {err}"
            ) from err
        gate = LiveGate(self.cfg.bind, self.cfg.port, int(self._server.port))
        try:
            gate.start()
        except OSError as err:
            self.stop()
            raise LiveViewError(
                f"live: cannot serve on {self.cfg.bind}:{self.cfg.port}: {type(err).__name__}: {err}"
            ) from err
        self._gate = gate
        log.info("live view on ws://%s:%d (Foxglove WebSocket: foxglove.websocket.v1 or "
                 "foxglove.sdk.v1)", self.cfg.bind, self.port)

    def publish(self, topic: str, log_time: int, message: dict[str, Any]) -> None:
        """Send one message to every subscriber of ``topic`` (the recorder's tap)."""
        ch = self._channels.get(topic)
        if ch is None:
            return
        latched = _latched(topic)
        if not latched and not ch.has_sinks():
            return  # nobody looks: not even the encoding is paid
        try:
            data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
            if latched:
                with self._lock:
                    self._latest[topic] = (data, log_time)
            if ch.has_sinks():
                ch.log(data, log_time=log_time)
                self.sent += 1
        except Exception as err:  # supervision point: the live view must not stop the log
            if topic not in self._failed:
                self._failed.add(topic)
                log.warning("live view: cannot send %s: %s: %s", topic, type(err).__name__, err)

    def _resend_latest(self, topic: str) -> None:
        with self._lock:
            latest = self._latest.get(topic)
        ch = self._channels.get(topic)
        if latest is not None and ch is not None:
            ch.log(latest[0], log_time=latest[1])

    def stop(self) -> None:
        # The SDK's server first: it closes each viewer's WebSocket (the gate relays the
        # close frames), then the gate stops.
        server, self._server = self._server, None
        if server is not None:
            server.stop()
        gate, self._gate = self._gate, None
        if gate is not None:
            gate.stop()


def _listener(view: LiveView) -> ServerListener:
    """The SDK's callbacks (called from its own thread)."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Client, channel: ChannelView) -> None:
            if _latched(channel.topic):
                try:
                    view._resend_latest(channel.topic)
                except Exception as err:  # never let an error escape into the SDK's thread
                    log.warning("live view: resending %s failed: %s: %s", channel.topic,
                                type(err).__name__, err)

    return Listener()


if __name__ == "__main__":  # python -m onboard.daemon.live > docs/foxglove-layout.json
    import sys

    sys.stdout.write(json.dumps(json.loads(foxglove_layout()), indent=1) + "\n")
