"""The daemon's configuration: a typed, versioned model validated at start-up.

Precedence, lowest to highest (the one place it is defined; docs/daemon.md
repeats it for users):

1. defaults (the dataclass fields below);
2. the TOML file (``--config FILE``, else ``$RIVERINE_CONFIG``, else
   ``/etc/riverine/riverine.toml`` if it exists);
3. environment variables ``RIVERINE_<SECTION>_<KEY>`` (``RIVERINE_BOAT_ID``,
   ``RIVERINE_VEHICLE_URL``, ``RIVERINE_SENSORS_DEPTH_URL`` for a sensor named
   ``depth`` in the file, ...);
4. the command line (``--set section.key=value``, repeatable, and the shorthand
   options of ``riverine daemon``).

Values from the environment and the command line are strings; a key whose type is
not a string is read as a TOML value (``true``, ``8765``, ``0.5``, ``[1000]``).
Every problem is collected and reported together, each naming the key, the value
and where the value came from; unknown keys are errors (a typo must not silently
fall back to a default).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from drivers.shared.settings import coerce, type_name
from onboard.common.config_checks import (
    at_least,
    bind_address,
    boat_id_check,
    in_range,
    meta,
    socket_path,
    uids,
)
from onboard.common.config_sections import DataConfig as DataConfig
from onboard.common.config_sections import GeometryConfig as GeometryConfig
from onboard.common.config_sections import SensorConfig as SensorConfig
from onboard.common.config_sections import VehicleConfig as VehicleConfig
from onboard.common.errors import ConfigError
from onboard.sensors import registry as sensor_kinds

if TYPE_CHECKING:
    from onboard.vehicle.link import LinkConfig

CONFIG_VERSION = 1
DEFAULT_CONFIG_PATH = Path("/etc/riverine/riverine.toml")
ENV_PREFIX = "RIVERINE_"

@dataclass(frozen=True, slots=True)
class ControlConfig:
    socket: str = field(default="/run/riverine/control.sock", metadata=meta(
        "Unix control socket (mode 0660); at most 107 bytes (AF_UNIX)", socket_path))
    group: str = field(default="riverine", metadata=meta(
        "group owning the socket and allowed to use it; empty = the daemon's group"))
    allowed_uids: tuple[int, ...] = field(default=(), metadata=meta(
        "further uids allowed besides root, the daemon's user and members of group", uids))
    tcp_port: int = field(default=0, metadata=meta(
        "TCP control port; 0 = no TCP port (the default)", in_range(0, 65535)))
    tcp_bind: str = field(default="127.0.0.1", metadata=meta(
        "address of the TCP port, when enabled", bind_address))
    tcp_allow_commands: bool = field(default=False, metadata=meta(
        "TCP has no peer credentials: without this, TCP clients may only read status and logs"))


@dataclass(frozen=True, slots=True)
class MissionConfig:
    pause: Literal["loiter", "hold"] = field(default="loiter", metadata=meta(
        "pause mode; on moving water HOLD drifts downstream, LOITER holds position"))
    abort: Literal["rtl", "smart_rtl", "hold"] = field(default="rtl", metadata=meta(
        "what abort does"))
    arming: Literal["operator", "daemon"] = field(default="operator", metadata=meta(
        "operator: start requires an armed vehicle; daemon: start sets HOLD and arms"))


@dataclass(frozen=True, slots=True)
class LinkSection:
    """The ``[link]`` table; :func:`vehicle_link_config` turns it into the link's ``LinkConfig``."""

    gcs_heartbeats: bool = field(default=True, metadata=meta(
        "send 1 Hz GCS heartbeats so ArduPilot's GCS failsafe (FS_GCS_ENABLE) fires if "
        "the daemon or the link dies; false = none, and the GCS failsafe never fires"))
    system_id: int = field(default=245, metadata=meta(
        "the daemon's MAVLink system id; set the autopilot's SYSID_MYGCS to it",
        in_range(1, 255)))
    lost_after_s: float = field(default=3.0, metadata=meta(
        "no vehicle heartbeat for this long = link lost", in_range(0.5, 60)))
    serial_relay: bool = field(default=True, metadata=meta(
        "with a serial:// vehicle.url, the daemon owns the UART in a reader thread and "
        "hands MAVLink to MAVSDK over loopback (MAVSDK 4.1's own serial reader spins a "
        "CPU core); false = MAVSDK opens the port itself"))


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    flush_interval_s: float = field(default=1.0, metadata=meta(
        "flush and fsync the MCAP file this often (data at risk in a power cut)",
        in_range(0.1, 60)))
    split_mb: int = field(default=512, metadata=meta(
        "start a new part after this many MiB", in_range(1, 100_000)))
    split_minutes: float = field(default=60.0, metadata=meta(
        "start a new part after this many minutes", in_range(1, 24 * 60)))


@dataclass(frozen=True, slots=True)
class LiveConfig:
    enabled: bool = field(default=False, metadata=meta(
        "serve the recorder's channels live to Foxglove (Foxglove WebSocket protocol)"))
    bind: str = field(default="127.0.0.1", metadata=meta(
        "address of the live view; keep it local and reach it with ssh -L", bind_address))
    port: int = field(default=8765, metadata=meta(
        "TCP port of the live view (Foxglove's default 8765; 0 = any free port)",
        in_range(0, 65535)))


@dataclass(frozen=True, slots=True)
class ExecutorSection:
    """The ``[executor]`` table: the mission executor's own settings (docs/executor.md).

    The executor takes the rest from the other sections: its record and stored plan
    live under ``data.dir``, it refuses to start below ``data.min_free_mb`` free,
    pauses with ``mission.pause``, aborts with ``mission.abort`` and arms as
    ``mission.arming`` says.
    """

    operator_arm_timeout_s: float = field(default=120.0, metadata=meta(
        "with mission.arming = operator: how long start waits for the operator to arm", at_least(0)))
    min_battery_pct: float = field(default=30.0, metadata=meta(
        "start refuses below this battery charge", in_range(0, 100)))
    preflight_wait_s: float = field(default=5.0, metadata=meta(
        "how long start waits for telemetry it has not seen yet (fix, home, battery)", at_least(0)))
    ready_wait_s: float = field(default=30.0, metadata=meta(
        "how long start waits for the autopilot to say it is ready (EKF position, pre-arm "
        "checks) before refusing with the autopilot's reason", at_least(0)))
    max_mission_items: int = field(default=724, metadata=meta(
        "the autopilot's mission capacity, home included (724 fits 16 KiB; the planner's and the simulator's default too); a longer plan "
        "is flown in legs", at_least(2)))
    water_tolerance_m: float = field(default=0.5, metadata=meta(
        "how far a leg may stray outside the plan's water polygon", at_least(0)))
    resume_rewind_m: float = field(default=15.0, metadata=meta(
        "resume re-flies this much of the survey line before the interruption", at_least(0)))
    upload_geofence: bool = field(default=False, metadata=meta(
        "also upload the plan's water as the autopilot's fence"))
    verify_upload: bool = field(default=True, metadata=meta(
        "read the mission back after upload and compare it item by item"))
    verify_on_attach: bool = field(default=True, metadata=meta(
        "on re-attach, read the autopilot's mission back and compare it with the stored plan"))
    persist_interval_s: float = field(default=2.0, metadata=meta(
        "write the mission record at most this often while running", at_least(0)))
    mode_settle_s: float = field(default=3.0, metadata=meta(
        "after the daemon commands a mode, how long a different reported mode is not an "
        "override", at_least(0)))
    mode_command_timeout_s: float = field(default=5.0, metadata=meta(
        "how long a mode change may take to be reported", at_least(0)))
    on_link_regained: Literal["continue", "pause"] = field(default="continue", metadata=meta(
        "after a link loss the autopilot carries on; on reconnect continue re-attaches, "
        "pause re-attaches and pauses until the operator resumes"))


@dataclass(frozen=True, slots=True)
class Config:
    version: int = field(default=CONFIG_VERSION, metadata=meta("config format version"))
    boat_id: str = field(default="riverine", metadata=meta("name of this boat", boat_id_check))
    log_level: Literal["debug", "info", "warning", "error"] = field(
        default="info", metadata=meta("daemon log level"))
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    sensors: tuple[SensorConfig, ...] = ()
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    data: DataConfig = field(default_factory=DataConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    link: LinkSection = field(default_factory=LinkSection)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    executor: ExecutorSection = field(default_factory=ExecutorSection)

    @property
    def logs_dir(self) -> Path:
        return Path(self.data.dir) / "logs"

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for the MCAP metadata record and ``config check --json``)."""
        d = dataclasses.asdict(self)
        d["sensors"] = {s.name: s.as_dict() for s in self.sensors}
        return d


_SECTIONS: dict[str, type[Any]] = {
    "vehicle": VehicleConfig, "data": DataConfig, "control": ControlConfig,
    "mission": MissionConfig, "link": LinkSection, "recorder": RecorderConfig,
    "live": LiveConfig, "executor": ExecutorSection, "geometry": GeometryConfig,
}

#: Keys the executor had in its own table before ``[executor]`` was a section: where they are now.
_MOVED_FROM_EXECUTOR = {"data_dir": "data.dir", "pause_mode": "mission.pause",
                        "abort_mode": "mission.abort", "arm": "mission.arming",
                        "min_free_disk_mb": "data.min_free_mb"}


# --------------------------------------------------------------------------- loading


@dataclass(slots=True)
class _Layered:
    """The raw merged tree plus, for every dotted key, where its value came from."""

    tree: dict[str, Any] = field(default_factory=dict)
    origin: dict[str, str] = field(default_factory=dict)

    def put(self, dotted: str, value: Any, origin: str) -> None:
        parts = dotted.split(".")
        node = self.tree
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                nxt = node[p] = {}
            node = nxt
        node[parts[-1]] = value
        self.origin[dotted] = origin

    def merge(self, tree: Mapping[str, Any], origin: str, prefix: str = "") -> None:
        for k, v in tree.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict) and v:
                self.merge(v, origin, key + ".")
            else:
                self.put(key, v, origin)


def _hints(cls: type[Any]) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _from_string(tp: Any, text: str) -> Any:
    """A value given as text (environment, command line), typed by the field."""
    if tp is str or (typing.get_origin(tp) is Literal and all(
            isinstance(a, str) for a in typing.get_args(tp))):
        return text
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _keys(cls: type[Any]) -> dict[str, dataclasses.Field[Any]]:
    """The settable keys of a section (a sensor's name is its table's, not a key)."""
    return {f.name: f for f in dataclasses.fields(cls)
            if f.name != "name" and not f.metadata.get("internal")}


def _build(cls: type[Any], raw: Mapping[str, Any], prefix: str, layered: _Layered,
           problems: list[str], extra: Mapping[str, Any] | None = None,
           others: frozenset[str] = frozenset()) -> Any:
    """``others``: keys of the same table that another class builds (a sensor kind's own)."""
    hints = _hints(cls)
    names = _keys(cls)
    kwargs: dict[str, Any] = dict(extra or {})
    for key, value in raw.items():
        dotted = f"{prefix}{key}"
        if key in others:
            continue
        if key not in names:
            problems.append(f"{dotted} = {value!r} ({layered.origin.get(dotted, '?')}): "
                            f"unknown key; known keys: {', '.join(sorted({*names, *others}))}")
            continue
        tp = hints[key]
        ok, typed = coerce(tp, value)
        where = layered.origin.get(dotted, "?")
        if not ok:
            problems.append(f"{dotted} = {value!r} ({where}): expected {type_name(tp)}")
            continue
        if isinstance(typed, float) and not math.isfinite(typed):
            # TOML has nan and inf; no setting means "never" or "forever" by them.
            problems.append(f"{dotted} = {value!r} ({where}): expected a finite number")
            continue
        if isinstance(typed, str) and "\0" in typed:
            problems.append(f"{dotted} = {value!r} ({where}): a NUL character is not allowed")
            continue
        check = names[key].metadata.get("check")
        msg = check(typed) if check else None
        if msg:
            problems.append(f"{dotted} = {value!r} ({where}): {msg}")
            continue
        kwargs[key] = typed
    return cls(**kwargs)


def _validate(layered: _Layered) -> tuple[Config | None, list[str]]:
    problems: list[str] = []
    tree = layered.tree
    top: dict[str, Any] = {}
    sections: dict[str, Any] = {}
    sensors: list[SensorConfig] = []
    for key, value in tree.items():
        if key in _SECTIONS:
            if not isinstance(value, dict):
                problems.append(f"{key} = {value!r}: expected a table [{key}]")
                continue
            if key == "executor":
                value = _moved_keys(value, layered, problems)
            sections[key] = _build(_SECTIONS[key], value, f"{key}.", layered, problems)
        elif key == "sensors":
            if not isinstance(value, dict):
                problems.append(f"sensors = {value!r}: expected tables [sensors.<name>]")
                continue
            for name, body in value.items():
                if not isinstance(body, dict):
                    problems.append(f"sensors.{name} = {body!r}: expected a table "
                                    f"[sensors.{name}]")
                    continue
                if not re.fullmatch(r"[a-z][a-z0-9_]{0,31}", name):
                    problems.append(f"sensors.{name} = {name!r}: a sensor name is 1-32 "
                                    "lower-case letters, digits or '_', starting with a letter")
                    continue
                sensors.append(_build_sensor(name, body, layered, problems))
        else:
            top[key] = value
    cfg_top = _build(Config, {k: v for k, v in top.items()}, "", layered, problems)
    if cfg_top.version != CONFIG_VERSION:
        problems.append(f"version = {cfg_top.version!r} ({layered.origin.get('version', '?')}): "
                        f"this riverine reads config version {CONFIG_VERSION}")
    urls: dict[str, str] = {}
    for s in sensors:
        if s.url in urls and not s.url.startswith("loop://"):
            problems.append(f"sensors.{s.name}.url = {s.url!r}: already used by "
                            f"sensors.{urls[s.url]}")
        urls.setdefault(s.url, s.name)
    if problems:
        return None, problems
    cfg = dataclasses.replace(cfg_top, sensors=tuple(sensors), **sections)
    problems.extend(_cross_checks(cfg, layered))
    if problems:
        return None, problems
    return cfg, []


def _build_sensor(name: str, body: Mapping[str, Any], layered: _Layered,
                  problems: list[str]) -> SensorConfig:
    """``[sensors.<name>]``: the common keys, and the kind's own (its ``settings`` class)."""
    prefix = f"sensors.{name}."
    kind = sensor_kinds.kinds().get(body.get("kind", "depth"))  # a bad kind: _build says so
    own = kind.settings if kind is not None else None
    own_keys = frozenset(_keys(own)) if own is not None else frozenset()
    cfg: SensorConfig = _build(SensorConfig, body, prefix, layered, problems,
                               extra={"name": name}, others=own_keys)
    if own is None:
        return cfg
    settings = _build(own, {k: v for k, v in body.items() if k in own_keys}, prefix, layered,
                      problems)
    return dataclasses.replace(cfg, settings=settings)


def _sensor_hints(kind: str | None = None) -> dict[str, Any]:
    """Key -> type of a sensor's table: the common keys and the kind's (every kind's: None)."""
    hints = {k: v for k, v in _hints(SensorConfig).items() if k in _keys(SensorConfig)}
    for k in sensor_kinds.kinds().values():
        if k.settings is not None and kind in (None, k.name):
            hints.update({n: t for n, t in _hints(k.settings).items() if n in _keys(k.settings)})
    return hints


def _cross_checks(cfg: Config, layered: _Layered) -> list[str]:
    """Limits the daemon meets at start that no single key shows."""
    problems: list[str] = []
    ctl, live = cfg.control, cfg.live

    def where(key: str) -> str:
        return layered.origin.get(key, "default")

    if live.enabled and ctl.tcp_port and live.port == ctl.tcp_port:
        problems.append(f"live.port = {live.port} ({where('live.port')}): the same port as"
                        f" control.tcp_port ({where('control.tcp_port')}); one of them could"
                        " not be opened")
    if cfg.vehicle.url.startswith("serial://"):
        device = cfg.vehicle.url.split("://", 1)[1].rpartition(":")[0] or \
            cfg.vehicle.url.split("://", 1)[1]
        for s in cfg.sensors:
            if os.path.normpath(s.url) == os.path.normpath(device):
                problems.append(f"sensors.{s.name}.url = {s.url!r} ({where(f'sensors.{s.name}.url')}):"
                                f" the autopilot's port (vehicle.url = {cfg.vehicle.url!r});"
                                " a serial port has one reader")
    return problems


def _moved_keys(table: dict[str, Any], layered: _Layered, problems: list[str]) -> dict[str, Any]:
    """``[executor]`` without the keys that live in ``[data]`` and ``[mission]`` (each one a problem)."""
    for key in sorted(table.keys() & _MOVED_FROM_EXECUTOR.keys()):
        problems.append(f"executor.{key} = {table[key]!r} ({layered.origin.get('executor.' + key, '?')})"
                        f": set {_MOVED_FROM_EXECUTOR[key]} instead")
    return {k: v for k, v in table.items() if k not in _MOVED_FROM_EXECUTOR}


def vehicle_link_config(cfg: Config) -> LinkConfig:
    """The vehicle link's settings (``onboard.vehicle.link.LinkConfig``) from ``[vehicle]`` and ``[link]``."""
    # Imported here: `riverine config check` and `status` never open the link.
    from onboard.vehicle.link import LinkConfig

    rates = dict(LinkConfig(url=cfg.vehicle.url).rates_hz)
    rates["GLOBAL_POSITION_INT"] = cfg.vehicle.position_rate_hz
    return LinkConfig(url=cfg.vehicle.url, connect_timeout_s=cfg.vehicle.connect_timeout_s,
                      heartbeat_timeout_s=cfg.link.lost_after_s,
                      gcs_heartbeats=cfg.link.gcs_heartbeats, system_id=cfg.link.system_id,
                      serial_relay=cfg.link.serial_relay, rates_hz=rates)


def _env_keys(layered: _Layered) -> dict[str, tuple[str, Any]]:
    """Environment variable name -> (dotted key, field type), for every settable key."""
    out: dict[str, tuple[str, Any]] = {}
    top_hints = _hints(Config)
    for f in dataclasses.fields(Config):
        if f.name not in _SECTIONS and f.name != "sensors":
            out[f"{ENV_PREFIX}{f.name.upper()}"] = (f.name, top_hints[f.name])
    for sec, cls in _SECTIONS.items():
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            out[f"{ENV_PREFIX}{sec.upper()}_{f.name.upper()}"] = (f"{sec}.{f.name}", hints[f.name])
    sensors = layered.tree.get("sensors")
    if isinstance(sensors, dict):
        for name, body in sensors.items():
            kind = body.get("kind", "depth") if isinstance(body, dict) else None
            for key, tp in _sensor_hints(kind if isinstance(kind, str) else None).items():
                out[f"{ENV_PREFIX}SENSORS_{name.upper()}_{key.upper()}"] = (
                    f"sensors.{name}.{key}", tp)
    return out


def _field_type(dotted: str) -> Any:
    parts = dotted.split(".")
    try:
        if len(parts) == 1:
            return _hints(Config)[parts[0]]
        if parts[0] in _SECTIONS and len(parts) == 2:
            return _hints(_SECTIONS[parts[0]])[parts[1]]
        if parts[0] == "sensors" and len(parts) == 3:
            return _sensor_hints()[parts[2]]
    except KeyError:
        pass
    return str


def default_path(environ: Mapping[str, str]) -> Path | None:
    """The config file to read when none was named."""
    env = environ.get(f"{ENV_PREFIX}CONFIG")
    if env:
        return Path(env)
    return DEFAULT_CONFIG_PATH if DEFAULT_CONFIG_PATH.exists() else None


def load_config(path: Path | str | None = None, *, environ: Mapping[str, str] | None = None,
                overrides: Mapping[str, str] | None = None,
                use_default_path: bool = True, values: Mapping[str, Any] | None = None) -> Config:
    """Defaults < file < environment < ``values`` < ``overrides`` (dotted key -> text).

    ``values`` are typed values a program gives (dotted key -> value, checked like
    the file's): ``python -m onboard.executor`` passes its settings so.

    Raises
    ------
    ConfigError
        With every problem found, each naming the key, the value and its origin.
    """
    environ = os.environ if environ is None else environ
    layered = _Layered()
    source = "configuration"
    if path is None and use_default_path:
        path = default_path(environ)
    if path is not None:
        path = Path(path)
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError([f"cannot read the file: {err.strerror or err}"], source) from err
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ConfigError([f"not valid TOML: {err}"], source) from err
        layered.merge(data, f"file {path.name}")
    env_map = _env_keys(layered)
    env_problems: list[str] = []
    section_prefixes = tuple(f"{ENV_PREFIX}{s.upper()}_"
                             for s in (*_SECTIONS, "sensors"))
    for name, text in sorted(environ.items()):
        if name in env_map:
            dotted, tp = env_map[name]
            layered.put(dotted, _from_string(tp, text), f"environment {name}")
        elif name.startswith(section_prefixes):
            # Aimed at a section but matching no key: a typo must not pass silently.
            env_problems.append(f"environment {name} = {text!r}: no such configuration key "
                                "(sensor keys exist only for sensors named in the file)")
    for dotted, value in (values or {}).items():
        layered.put(dotted, value, "the program")
    for dotted, text in (overrides or {}).items():
        layered.put(dotted, _from_string(_field_type(dotted), text), "command line")
    cfg, problems = _validate(layered)
    problems = env_problems + problems
    if cfg is None or problems:
        raise ConfigError(problems, source)
    return cfg


def parse_set_options(items: list[str] | None) -> dict[str, str]:
    """``["vehicle.url=udpin://..."]`` -> ``{"vehicle.url": "udpin://..."}``."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError([f"--set {item!r}: expected section.key=value"], "command line")
        out[key.strip()] = value
    return out


def describe_keys() -> list[tuple[str, str, str, str]]:
    """(key, type, default, meaning) for every key, for ``riverine config keys``."""
    rows: list[tuple[str, str, str, str]] = []

    def add(prefix: str, cls: type[Any], skip: tuple[str, ...] = (), note: str = "") -> None:
        hints = _hints(cls)
        for f in _keys(cls).values():
            if f.name in skip:
                continue
            default: Any = f.default if f.default is not dataclasses.MISSING else ""
            choices = f.metadata.get("choices")
            tp = "one of " + ", ".join(map(repr, choices())) if choices else type_name(hints[f.name])
            doc = f.metadata["doc_of"]() if "doc_of" in f.metadata else f.metadata.get("doc", "")
            rows.append((f"{prefix}{f.name}", tp, repr(default), note + doc))

    add("", Config, skip=(*_SECTIONS, "sensors"))
    for sec, cls in _SECTIONS.items():
        add(f"{sec}.", cls)
    add("sensors.<name>.", SensorConfig)
    for kind in sensor_kinds.kinds().values():
        if kind.settings is not None:
            add("sensors.<name>.", kind.settings, note=f"({kind.name} sensors) ")
    return rows

