"""The sensor registry: every serial sensor kind, declared once, found here.

A kind (``[sensors.<name>] kind = "depth"``) is one :class:`SensorKind` in one module:
its own configuration keys and their checks, the :mod:`drivers` session that reads it,
its MCAP topics and JSON schemas, how the recorder stores each of its readings, what
``riverine status`` shows of it, and its simulated twin. The config, the daemon's
sensor hub and recording, the recorder, the live view, ``riverine config check``,
``riverine status`` and the simulator ask this registry; none of them names a kind.

The kinds are the modules of :mod:`onboard.sensors` (every module but this one),
imported the first time the registry is asked; another module (a test's) registers
a kind by calling :func:`register` when it is imported. Standard library only at
import: ``riverine status`` and ``config check`` load it on the Pi over SSH; a kind
imports its driver and its twin inside the methods that need them.
"""

from __future__ import annotations

import importlib
import math
import pkgutil
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from drivers.session import SerialSession, SessionEvent

# --- JSON schema parts every topic uses (docs/contracts.md) -------------------------
TIME: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}
MONO: dict[str, Any] = {
    "type": "integer",
    "description": "the Pi's monotonic receipt time, ns (CLOCK_MONOTONIC)",
}
NUM_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}
INT_OR_NULL: dict[str, Any] = {"type": ["integer", "null"]}


def time_field(utc_ns: int) -> dict[str, int]:
    """A Foxglove ``time`` ({sec, nsec}) from UTC nanoseconds."""
    sec, nsec = divmod(max(utc_ns, 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def finite(x: float | None) -> float | None:
    """``x``, or None for None, NaN and infinities (JSON has none of them)."""
    return x if x is not None and math.isfinite(x) else None


def fmt_num(v: Any, fmt: str, unit: str = "", missing: str = "--") -> str:
    """A status value as text (``missing`` when there is none), for status lines."""
    if v is None:
        return missing
    try:
        return f"{format(float(v), fmt)}{unit}"
    except (TypeError, ValueError):
        return missing


@dataclass(frozen=True, slots=True)
class Topic:
    """One MCAP channel (and live-view channel).

    ``order`` places it among the log's channels (the core topics are 10, 20, ... in
    ``onboard/recorder/schemas.py``); ``lazy`` channels are registered at their first
    message, so a file without them is what it was before they existed; ``latched``
    topics are sent at once to a new live-view subscriber.
    """

    name: str
    schema: dict[str, Any]
    order: float = 1000.0
    lazy: bool = True
    latched: bool = False


class Recording(Protocol):
    """What a kind's :meth:`SensorKind.record` may ask of the recorder."""

    def observe(self, utc_ns: int, mono_ns: int) -> None:
        """A receipt time (the recorder's clock watch)."""

    def stamp(self, mono_ns: int) -> dict[str, int]:
        """The Foxglove ``time`` of a monotonic instant, on the log's clock."""

    def write(self, topic: str, mono_ns: int, message: dict[str, Any]) -> None:
        """One message (never raises; the live view gets it too)."""

    def place(self, reading: Any) -> None:
        """Place a sounding on the boat's track; the kind's :meth:`SensorKind.write_placed`
        writes it once placed."""


class SensorConfig(Protocol):
    """One ``[sensors.<name>]`` table (``onboard.common.config.SensorConfig``): the common
    keys, and ``settings``, the kind's own (an instance of its ``settings`` class, or None)."""

    @property
    def name(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def url(self) -> str: ...
    @property
    def baud(self) -> int: ...
    @property
    def latency_s(self) -> float: ...
    @property
    def offset_m(self) -> float: ...
    @property
    def required(self) -> bool: ...
    @property
    def settings(self) -> Any: ...


class SensorLike(Protocol):
    """The hub's view of one configured sensor (``onboard.daemon.sensor_hub.SensorState``)."""

    @property
    def cfg(self) -> SensorConfig: ...
    @property
    def latest(self) -> Any: ...
    @property
    def latest_mono_ns(self) -> int: ...
    @property
    def state(self) -> str: ...


class SensorKind:
    """A sensor kind. Subclass it in the kind's module, then :func:`register` an instance.

    Class attributes: ``name`` (the config's ``kind`` value), ``doc`` (one line for
    ``riverine config keys``), ``settings`` (a frozen dataclass of the kind's own keys
    under ``[sensors.<name>]``, each field with ``metadata=meta(doc, check)`` as the
    config's sections, or None), ``topics``, ``status_key`` (its entry in ``riverine
    status``) and the session events that mean the sensor was lost or is back.
    """

    name: str = ""
    doc: str = ""
    settings: type[Any] | None = None
    topics: tuple[Topic, ...] = ()
    status_key: str = ""
    lost_events: frozenset[str] = frozenset()
    regained_events: frozenset[str] = frozenset()
    #: The survey's sounder: the first sensor of such a kind gives ``riverine.survey_setup``
    #: its draft (``offset_m``), latency and assumed sound speed (docs/contracts.md).
    sounder: bool = False

    # -- the daemon -------------------------------------------------------------------
    def session(self, cfg: SensorConfig) -> SerialSession[Any]:
        """The driver's session for one configured sensor (not started)."""
        raise NotImplementedError

    def reading_types(self) -> tuple[type[Any], ...]:
        """The types of what the session publishes (the recorder dispatches on them)."""
        raise NotImplementedError

    def counts(self, item: Any) -> bool:
        """Whether ``item`` counts as a reading in the status (a rejected record does not)."""
        return True

    def is_latest(self, item: Any) -> bool:
        """Whether ``item`` becomes the sensor's latest reading in the status."""
        return True

    # -- the recorder -----------------------------------------------------------------
    def record(self, rec: Recording, item: Any) -> None:
        """Store one of :meth:`reading_types` (default: nothing)."""

    def write_placed(self, rec: Recording, placement: Any) -> None:
        """Write a reading :meth:`Recording.place` placed (kinds that place only)."""
        raise NotImplementedError

    # -- status -----------------------------------------------------------------------
    def status(self, sensors: list[SensorLike], now_ns: int) -> dict[str, Any]:
        """This kind's entry in ``riverine status`` (``{}`` when none is configured): the
        first sensor's name and state, and with a reading :meth:`latest_fields` and its age."""
        for st in sensors:
            d: dict[str, Any] = {"sensor": st.cfg.name, "state": st.state}
            if st.latest is not None:
                d.update(self.latest_fields(st.latest, st.cfg))
                d["age_s"] = round((now_ns - st.latest_mono_ns) / 1e9, 1)
            return d
        return {}

    def latest_fields(self, latest: Any, cfg: SensorConfig) -> dict[str, Any]:
        """What :meth:`status` shows of the latest reading."""
        return {}

    def status_line(self, d: Mapping[str, Any]) -> str:
        """One line of at most 60 columns for ``riverine status`` (``{}``: not configured)."""
        return f"{self.status_key[:5]:5} {d.get('state', '--') if d else '--'}"

    # -- the simulator ----------------------------------------------------------------
    def twin(self, device: Any, clock: Any, **options: Any) -> Any:
        """The simulated device (``onboard.sim.sensors.Twin``) writing to ``device``."""
        raise NotImplementedError


_KINDS: dict[str, SensorKind] = {}
_BY_TYPE: dict[type[Any], SensorKind] = {}
_lock = threading.Lock()
_loaded = False
_generation = 0


def generation() -> int:
    """Changes whenever a kind is registered (those who cache the kinds' topics look)."""
    _load()
    return _generation


def register(kind: SensorKind) -> SensorKind:
    """Add ``kind`` (a second kind of the same name replaces the first: a reload)."""
    global _generation
    if not kind.name or not kind.name.isidentifier():
        raise ValueError(f"sensor kind {kind.name!r}: expected a lower-case identifier")
    if not kind.status_key or kind.status_key in RESERVED_STATUS_KEYS:
        raise ValueError(f"sensor kind {kind.name!r}: status_key {kind.status_key!r} is "
                         "empty or the daemon's own")
    taken = {t.name for k in _KINDS.values() if k.name != kind.name for t in k.topics}
    clash = sorted(taken & {t.name for t in kind.topics})
    if clash:
        raise ValueError(f"sensor kind {kind.name!r}: topics {clash} belong to another kind")
    _KINDS[kind.name] = kind
    _BY_TYPE.clear()
    _generation += 1
    return kind


def unregister(name: str) -> None:
    """Remove the kind called ``name`` (a test's kind, after the test)."""
    global _generation
    if _KINDS.pop(name, None) is not None:
        _BY_TYPE.clear()
        _generation += 1


#: Status keys the daemon's status already has: no kind may take one.
RESERVED_STATUS_KEYS = frozenset({"boat_id", "version", "pid", "locks", "uptime_s", "sentence",
                                  "health", "mission", "vehicle", "tasks", "sensors",
                                  "recorder", "live"})


def _load() -> None:
    global _loaded
    if _loaded:
        return
    with _lock:
        if _loaded:
            return
        import onboard.sensors as pkg

        for mod in pkgutil.iter_modules(pkg.__path__):
            if mod.name != "registry" and not mod.name.startswith("_"):
                importlib.import_module(f"{pkg.__name__}.{mod.name}")
        _loaded = True


def kinds() -> dict[str, SensorKind]:
    """Every kind, by name, in the order registered (the package's modules by name first)."""
    _load()
    return dict(_KINDS)


def names() -> tuple[str, ...]:
    return tuple(kinds())


def get(name: str) -> SensorKind:
    """The kind called ``name``; KeyError when there is none."""
    return kinds()[name]


def for_reading(item: Any) -> SensorKind | None:
    """The kind whose session publishes ``item``'s type (None: not a sensor's reading)."""
    if not _BY_TYPE:
        for k in kinds().values():
            for tp in k.reading_types():
                _BY_TYPE[tp] = k
    return _BY_TYPE.get(type(item))


def topics() -> Iterator[Topic]:
    """Every kind's topics."""
    for k in kinds().values():
        yield from k.topics


def event_meaning(ev: SessionEvent, kind: SensorKind | None) -> str:
    """``"lost"``, ``"regained"`` or ``"other"``: what a session event says of the sensor."""
    if ev.kind == "state":
        return "regained" if str(ev.state) == "connected" else "lost"
    if ev.kind == "resumed":
        return "regained"
    if kind is not None and ev.kind in kind.lost_events:
        return "lost"
    if kind is not None and ev.kind in kind.regained_events:
        return "regained"
    return "other"


def kind_problem(value: str) -> str | None:
    """The config's check of a ``kind`` value: None, or the kinds it may be."""
    known = names()
    return None if value in known else f"expected one of {', '.join(known)}"


