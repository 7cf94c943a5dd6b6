"""Session layer: one device on one port — state, reconnects, statistics, events.

:class:`LinkMonitor` is the pure state machine (times passed in, no I/O, testable
with a fake clock). :class:`SerialSession` runs it: it opens the port by URL,
starts a :class:`~drivers.transport.PortReader`, reconnects with capped
exponential backoff when the port is lost (WARNING on the first failure of an
outage, DEBUG after), and publishes readings and events on bounded queues.

States (:class:`SessionState`):

- ``disconnected`` — the port is not open (never opened, unplugged, failing to open);
- ``connected`` — the port is open and a valid sentence arrived within ``silent_after_s``
  (also the state right after opening, until ``silent_after_s`` passes);
- ``silent`` — the port is open but no usable sentence for ``silent_after_s``:
  sounder off, wrong baud rate (bytes arrive, sentences do not), cable broken,
  or sentences that arrive but are all rejected (a sounder sending ``NaN``) or
  of types this device does not use (the message says which).

A *usable* sentence is one the session turns into a reading (or recognises as a
duplicate of one): only those keep the state ``connected``. Every frame is
accounted for in :class:`Statistics`: used, ``unknown`` (a valid sentence of a
type the device does not use) or ``rejected`` under a named reason
(:data:`drivers.errors.REJECT_REASONS`).

Detecting a device's return: while disconnected the session retries every
``backoff`` seconds, doubling from ``backoff_initial_s`` to ``backoff_max_s``
(default 0.1 → 1.0 s), so a re-plugged device is open again within
``backoff_max_s`` plus the open time — under the required 2 s.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import time
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Generic, Self, TypeVar

from drivers.errors import DriverRuntimeError
from drivers.nmea import NmeaDecoder
from drivers.port import PortConfig as PortConfig
from drivers.port import check_field_types as check_field_types
from drivers.port import config_from_dict as config_from_dict
from drivers.shared.backoff import Backoff
from drivers.transport import PortLost, PortReader, Received, open_port_async

log = logging.getLogger(__name__)

T = TypeVar("T")

#: How often the supervisor wakes when nothing arrives (state and timer checks).
TICK_S = 0.1
#: A connection that lasted this long resets the reconnect backoff.
HEALTHY_S = 2.0
#: Rejected sentences are reported as a ``"rejected"`` event at once, then at most
#: this often (a sounder sending NaN at 10 Hz gives one event per period, not ten a
#: second); every one is counted in ``Statistics.rejected`` by its reason.
REJECT_REPORT_S = 10.0


class SessionState(enum.StrEnum):
    """The state of one serial device's session (the vehicle link's is ``onboard.vehicle.link.LinkState``)."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    SILENT = "silent"


@dataclass(frozen=True, slots=True)
class SessionEvent:
    """Something a crew or a log should know about.

    ``kind``: ``"state"`` (``state`` changed), ``"open_failed"`` (the first failed
    open of an outage, when the state was already ``disconnected``), ``"resumed"`` (valid sentences again
    after an outage; ``gap_s`` is the time since the last valid sentence before it),
    ``"rejected"`` (sentences were rejected since the last such event: at once, then at
    most every :data:`REJECT_REPORT_S`; the message gives the counts by reason and the
    last rejected sentence),
    and the side-scan's ``"not_recording"``, ``"recording"``, ``"no_status"``,
    ``"status_resumed"``, ``"errors"``.
    """

    device: str
    kind: str
    state: SessionState
    message: str
    t_mono_ns: int
    t_utc_ns: int
    gap_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class SessionStatus:
    """The link's state now, with a sentence a human can act on."""

    device: str
    url: str
    state: SessionState
    message: str
    since_mono_ns: int
    last_sentence_mono_ns: int | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Statistics:
    """Counters since the session started (snapshot)."""

    device: str
    url: str
    state: SessionState
    parsed: int  # sentences that framed and passed the checksum
    readings: int  # readings published (depth: after de-duplication)
    checksum_errors: int
    format_errors: int  # bad characters, bad address, bad fields
    unknown: int  # valid sentences of a type this session does not use
    garbage_bytes: int
    overlong_lines: int
    bytes_received: int
    reconnects: int  # successful re-opens after the port was lost
    open_failures: int
    gaps: int  # outages (disconnected or silent) that ended with valid sentences again
    longest_gap_s: float
    dropped: int  # oldest items dropped because a queue was full
    duplicates: int = 0  # depth: a ping already reported by another sentence type
    out_of_range: int = 0  # depth: readings flagged out of the sanity range
    #: frames rejected, by reason (drivers.errors.REJECT_REASONS); the checksum and
    #: format errors above are among them, and overlong lines and truncated frames too
    rejected: dict[str, int] = field(default_factory=dict)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["rejected_total"] = self.rejected_total
        return d


def rejected_text(rejected: Mapping[str, int]) -> str:
    """``"non_finite 3, bad_checksum 1"``: the most frequent first."""
    return ", ".join(f"{k} {v}" for k, v in sorted(rejected.items(), key=lambda kv: (-kv[1], kv[0])))


@dataclass(slots=True)
class Counters:
    """Mutable counters owned by a session (the loop thread only)."""

    unknown: int = 0
    format_errors: int = 0
    readings: int = 0
    reconnects: int = 0
    open_failures: int = 0
    gaps: int = 0
    longest_gap_s: float = 0.0
    dropped: int = 0
    duplicates: int = 0
    out_of_range: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # by the session (fields)
    last_rejected: str = ""

    def reject(self, reason: str, sentence: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.last_rejected = sentence


def _ns_to_s(ns: int) -> float:
    return ns / 1e9


@dataclass(slots=True)
class LinkMonitor:
    """Pure link state machine; every method takes the monotonic time in ns.

    Methods return the :class:`SessionEvent` objects to publish.
    """

    device: str
    silent_after_s: float
    state: SessionState = SessionState.DISCONNECTED
    message: str = "not opened yet"
    since_ns: int = 0
    opened_ns: int | None = None
    last_valid_ns: int | None = None
    outage: bool = False  # an outage started after valid data and has not ended
    counters: Counters = field(default_factory=Counters)

    def _set(self, state: SessionState, message: str, now_ns: int, utc_ns: int) -> list[SessionEvent]:
        self.message = message
        if state is self.state:
            return []
        self.state = state
        self.since_ns = now_ns
        return [SessionEvent(self.device, "state", state, message, now_ns, utc_ns)]

    def opened(self, now_ns: int, utc_ns: int, url: str) -> list[SessionEvent]:
        self.opened_ns = now_ns
        return self._set(SessionState.CONNECTED, f"port {url} open", now_ns, utc_ns)

    def lost(self, now_ns: int, utc_ns: int, reason: str) -> list[SessionEvent]:
        self.opened_ns = None
        if self.last_valid_ns is not None:
            self.outage = True
        return self._set(SessionState.DISCONNECTED, reason, now_ns, utc_ns)

    def open_failed(self, now_ns: int, utc_ns: int, reason: str, first: bool) -> list[SessionEvent]:
        """The port could not be opened; ``first`` of this outage gives an event."""
        events = self._set(SessionState.DISCONNECTED, reason, now_ns, utc_ns)
        if first and not events:
            events.append(
                SessionEvent(self.device, "open_failed", SessionState.DISCONNECTED, reason, now_ns, utc_ns)
            )
        return events

    def sentence(self, now_ns: int, utc_ns: int) -> list[SessionEvent]:
        """A valid sentence arrived at ``now_ns``."""
        events: list[SessionEvent] = []
        if self.outage and self.last_valid_ns is not None:
            gap_s = _ns_to_s(now_ns - self.last_valid_ns)
            self.counters.gaps += 1
            self.counters.longest_gap_s = max(self.counters.longest_gap_s, gap_s)
            events.append(
                SessionEvent(
                    self.device,
                    "resumed",
                    SessionState.CONNECTED,
                    f"valid sentences again after a gap of {gap_s:.2f} s",
                    now_ns,
                    utc_ns,
                    gap_s,
                )
            )
            self.outage = False
        self.last_valid_ns = now_ns
        events[:0] = self._set(SessionState.CONNECTED, "receiving", now_ns, utc_ns)
        return events

    def tick(self, now_ns: int, utc_ns: int, bytes_seen_ns: int, garbage_bytes: int,
             unusable: str = "") -> list[SessionEvent]:
        """Check for silence; ``bytes_seen_ns`` is when any byte last arrived;
        ``unusable`` says what arrived instead of usable sentences (counts by reason)."""
        if self.state is not SessionState.CONNECTED or self.opened_ns is None:
            return []
        reference = max(self.opened_ns, self.last_valid_ns or 0)
        if now_ns - reference < self.silent_after_s * 1e9:
            return []
        quiet_s = _ns_to_s(now_ns - reference)
        if bytes_seen_ns > reference and unusable:
            why = (
                f"sentences arrive but none usable for {quiet_s:.1f} s ({unusable})"
            )
        elif bytes_seen_ns > reference:
            why = (
                f"bytes arrive but no valid sentence for {quiet_s:.1f} s"
                f" ({garbage_bytes} garbage bytes so far): wrong baud rate or line noise?"
            )
        else:
            why = f"no data for {quiet_s:.1f} s: sounder off or cable broken?"
        if self.last_valid_ns is not None:
            self.outage = True
        return self._set(SessionState.SILENT, why, now_ns, utc_ns)


class SerialSession(Generic[T]):
    """Base of :class:`~drivers.depth.DepthSession` and
    :class:`~drivers.sidescan.SidescanSession`.

    Use as ``async with Session(...) as s: async for r in s.readings(): ...``.
    ``readings()`` and ``events()`` are single-consumer bounded queues (drop
    oldest, counted in ``Statistics.dropped``); for several consumers register
    synchronous listeners with :meth:`add_listener` (called in the loop thread,
    must not block). A consumer that uses only listeners passes ``queues=False``:
    otherwise the queues nobody reads fill up, and every later item is counted
    in ``Statistics.dropped`` as if data had been lost.
    """

    device = "serial"

    def __init__(self, port: PortConfig, *, queues: bool = True) -> None:
        self.port = port
        self._queues = queues
        self.decoder = NmeaDecoder(
            require_checksum=port.require_checksum, max_line_bytes=port.max_line_bytes
        )
        self.monitor = LinkMonitor(self.device, port.silent_after_s)
        self.counters = self.monitor.counters
        self._readings: asyncio.Queue[T | None] = asyncio.Queue(port.queue_size)
        self._events: asyncio.Queue[SessionEvent | None] = asyncio.Queue(port.queue_size)
        self._listeners: list[Callable[[T | SessionEvent], None]] = []
        self._failed_listeners: set[int] = set()
        self._task: asyncio.Task[None] | None = None
        self._reader: PortReader | None = None
        self._bytes_before = 0  # bytes received on earlier connections
        self._closing = False
        self._reported: dict[str, int] = {}  # rejections as of the last "rejected" event
        self._reported_ns: int | None = None
        self._since_usable: dict[str, int] = {}  # rejections when the last usable sentence came

    # -- public API ---------------------------------------------------------

    async def start(self) -> None:
        if self._task is not None:
            return
        self._task = asyncio.get_running_loop().create_task(
            self._supervise(), name=f"riverine-{self.device}-session"
        )
        self._task.add_done_callback(self._supervisor_done)

    def _supervisor_done(self, task: asyncio.Task[None]) -> None:
        # Supervision point: a bug in a handler must not leave a session that
        # looks alive. Log it with its type, and let the status say so.
        if task.cancelled() or task.exception() is None:
            return
        err = task.exception()
        log.error("%s session stopped: %s: %s", self.device, type(err).__name__, err, exc_info=err)
        self.emit(
            self.monitor.lost(
                time.monotonic_ns(), time.time_ns(), f"driver failed: {type(err).__name__}: {err}"
            )
        )
        for q in (self._readings, self._events):
            self._put(q, None)

    async def close(self) -> None:
        """Stop reading and close the port; ends ``readings()`` and ``events()``."""
        self._closing = True
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                current = asyncio.current_task()
                if current is not None and current.cancelling():
                    raise  # we are being cancelled ourselves: do not swallow it
            except Exception as err:  # already logged and reported by _supervisor_done
                log.debug("%s session had failed: %s: %s", self.device, type(err).__name__, err)
        for q in (self._readings, self._events):
            self._put(q, None)

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def readings(self) -> AsyncIterator[T]:
        while True:
            item = await self._readings.get()
            if item is None:
                self._readings.put_nowait(None)  # so that a later iterator ends too
                return
            yield item

    async def events(self) -> AsyncIterator[SessionEvent]:
        while True:
            item = await self._events.get()
            if item is None:
                self._events.put_nowait(None)  # so that a later iterator ends too
                return
            yield item

    def add_listener(self, callback: Callable[[T | SessionEvent], None]) -> None:
        self._listeners.append(callback)

    @property
    def status(self) -> SessionStatus:
        m = self.monitor
        return SessionStatus(
            self.device, self.port.url, m.state, m.message, m.since_ns, m.last_valid_ns
        )

    def statistics(self) -> Statistics:
        d, f, c = self.decoder, self.decoder.framer, self.counters
        reader = self._reader
        return Statistics(
            device=self.device,
            url=self.port.url,
            state=self.monitor.state,
            parsed=d.sentences,
            readings=c.readings,
            checksum_errors=d.checksum_errors,
            format_errors=d.format_errors + c.format_errors,
            unknown=c.unknown,
            garbage_bytes=f.garbage_bytes,
            overlong_lines=f.overlong,
            bytes_received=self._bytes_before + (reader.bytes_received if reader else 0),
            reconnects=c.reconnects,
            open_failures=c.open_failures,
            gaps=c.gaps,
            longest_gap_s=c.longest_gap_s,
            dropped=c.dropped + (reader.inbox.dropped if reader else 0),
            duplicates=c.duplicates,
            out_of_range=c.out_of_range,
            rejected=self._rejected(),
        )

    def _rejected(self) -> dict[str, int]:
        f = self.decoder.framer
        out = dict(self.decoder.rejected)
        for reason, n in (("overlong", f.overlong), ("truncated", f.partial_dropped),
                          *self.counters.rejected.items()):
            if n:
                out[reason] = out.get(reason, 0) + n
        return out

    def _last_rejected(self) -> str:
        return self.counters.last_rejected or self.decoder.last_rejected

    # -- for subclasses -----------------------------------------------------

    def handle(self, rx: Received) -> None:
        """Interpret one verified sentence; call :meth:`usable` first if it is one
        the device uses (it keeps the link ``connected``), :meth:`reject` if its
        fields are bad, then :meth:`publish` / :meth:`emit`."""
        raise NotImplementedError

    def usable(self, rx: Received) -> None:
        """``rx`` is a sentence this device uses: the link is alive."""
        self.emit(self.monitor.sentence(rx.t_mono_ns, rx.t_utc_ns))
        self._since_usable = self._rejected()
        self._since_usable["unknown"] = self.counters.unknown

    def reject(self, reason: str, rx: Received) -> None:
        """``rx`` framed and passed its checksum, but its fields are unusable."""
        self.counters.reject(reason, rx.sentence.raw)

    def on_tick(self, now_ns: int, utc_ns: int) -> None:
        """Timers of the subclass (called at least every ``TICK_S``)."""

    def publish(self, item: T, *, count: bool = True) -> None:
        """Hand ``item`` to the consumers; ``count=False`` for a record of a
        rejected sentence (counted in ``rejected``, not ``readings``)."""
        if count:
            self.counters.readings += 1
        if self._queues:
            self._put(self._readings, item)
        self._notify(item)

    def emit(self, events: list[SessionEvent]) -> None:
        for ev in events:
            bad = ev.state is not SessionState.CONNECTED or ev.kind not in ("state", "resumed")
            level = logging.WARNING if bad else logging.INFO
            log.log(level, "%s %s: %s", self.device, ev.kind, ev.message)
            if self._queues:
                self._put(self._events, ev)
            self._notify(ev)

    def _notify(self, item: T | SessionEvent) -> None:
        # Supervision point: a failing listener (a closed pipe, a bug in a
        # consumer) must not stop the driver. ERROR once per listener, then DEBUG.
        for cb in self._listeners:
            try:
                cb(item)
            except Exception as err:
                first = id(cb) not in self._failed_listeners
                self._failed_listeners.add(id(cb))
                log.log(
                    logging.ERROR if first else logging.DEBUG,
                    "%s listener %r failed: %s: %s",
                    self.device, cb, type(err).__name__, err,
                    exc_info=first,
                )

    # -- internals ----------------------------------------------------------

    def _put(self, q: asyncio.Queue[Any], item: Any) -> None:
        if q.full():
            q.get_nowait()
            self.counters.dropped += 1
        q.put_nowait(item)

    async def _supervise(self) -> None:
        loop = asyncio.get_running_loop()
        backoff = Backoff(self.port.backoff_initial_s, self.port.backoff_max_s)
        ever_opened = False
        failures = 0
        while not self._closing:
            try:
                port = await open_port_async(
                    self.port.url, self.port.baudrate, self.port.open_timeout_s
                )
            except DriverRuntimeError as err:
                self.counters.open_failures += 1
                failures += 1
                level = logging.WARNING if failures == 1 else logging.DEBUG
                log.log(level, "%s: %s; retrying in %.1f s", self.device, err, backoff.delay_s)
                self.emit(
                    self.monitor.open_failed(
                        time.monotonic_ns(), time.time_ns(), f"{err}; retrying", failures == 1
                    )
                )
                self.on_tick(time.monotonic_ns(), time.time_ns())
                await asyncio.sleep(backoff.take())
                continue
            if failures:
                log.info("%s: port %s open again after %d failures", self.device, self.port.url, failures)
            failures = 0
            opened_at = loop.time()
            if ever_opened:
                self.counters.reconnects += 1
            ever_opened = True
            reader = PortReader(port, self.port.url, self.decoder, loop, self.port.queue_size)
            self._reader = reader
            self.emit(self.monitor.opened(time.monotonic_ns(), time.time_ns(), self.port.url))
            try:
                await self._pump(reader)
            except PortLost as err:
                # logged at WARNING by emit() as the change to "disconnected"
                self.emit(self.monitor.lost(time.monotonic_ns(), time.time_ns(), str(err)))
            finally:
                await reader.close()
                self._bytes_before += reader.bytes_received
                self.counters.dropped += reader.inbox.dropped
                self._reader = None
            # A port that opens and fails at once (flaky USB, a peer that hangs
            # up) must not be re-opened in a tight loop: keep backing off until a
            # connection has lasted HEALTHY_S.
            if loop.time() - opened_at < HEALTHY_S:
                await asyncio.sleep(backoff.take())
            else:
                backoff.reset()

    def _unusable(self) -> str:
        """What arrived since the last usable sentence, for the silent state's message."""
        now = self._rejected()
        before = self._since_usable
        new = {k: n - before.get(k, 0) for k, n in now.items() if n > before.get(k, 0)}
        unknown = self.counters.unknown - before.get("unknown", 0)
        parts = []
        if new:
            parts.append(f"rejected: {rejected_text(new)}; last {self._last_rejected()[:60]!r}")
        if unknown > 0:
            parts.append(f"{unknown} of types a {self.device} device does not send")
        return "; ".join(parts)

    def _report_rejections(self, now_ns: int, utc_ns: int) -> None:
        now = self._rejected()
        if now == self._reported:
            return
        if self._reported_ns is not None and now_ns - self._reported_ns < REJECT_REPORT_S * 1e9:
            return
        new = {k: n - self._reported.get(k, 0) for k, n in now.items() if n > self._reported.get(k, 0)}
        self._reported, self._reported_ns = now, now_ns
        if not new:
            return
        count = sum(new.values())
        message = (f"rejected {count} sentence{'s' if count != 1 else ''}: {rejected_text(new)};"
                   f" last {self._last_rejected()[:80]!r}")
        self.emit([SessionEvent(self.device, "rejected", self.monitor.state, message, now_ns, utc_ns)])

    async def _pump(self, reader: PortReader) -> None:
        monitor = self.monitor
        while True:
            batch = await reader.inbox.get(TICK_S)
            for rx in batch:
                self.handle(rx)
            now_ns, utc_ns = time.monotonic_ns(), time.time_ns()
            self._report_rejections(now_ns, utc_ns)
            self.emit(
                monitor.tick(
                    now_ns, utc_ns, reader.last_bytes_mono_ns, self.decoder.framer.garbage_bytes,
                    self._unusable(),
                )
            )
            self.on_tick(now_ns, utc_ns)
