"""Where and how a serial device is opened (:class:`PortConfig`), and the check of a
driver's settings tables (unknown keys and wrong types name the key)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from drivers.errors import DriverConfigError
from drivers.nmea import MAX_LINE_BYTES
from drivers.shared.settings import wrong_types

C = TypeVar("C")


def check_field_types(obj: Any, where: str) -> None:
    """Reject values of the wrong type (a TOML string where a number belongs)."""
    for name, hint, value in wrong_types(obj):
        raise DriverConfigError(f"{where} {name}: expected {hint}, got {value!r}")


def config_from_dict(cls: type[C], data: Mapping[str, Any], where: str) -> C:
    """Build a config dataclass from a TOML/JSON table; unknown keys and wrong
    types are :class:`DriverConfigError` naming ``where`` and the key."""
    if not isinstance(data, Mapping):
        raise DriverConfigError(f"{where}: expected a table, got {data!r}")
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise DriverConfigError(f"{where}: unknown keys {unknown}; expected some of {sorted(known)}")
    try:
        return cls(**data)
    except TypeError as err:
        raise DriverConfigError(f"{where}: {err}") from err


@dataclass(frozen=True, slots=True)
class PortConfig:
    """Where and how to open the device. Validated on construction."""

    url: str
    baudrate: int = 4800
    require_checksum: bool = True
    max_line_bytes: int = MAX_LINE_BYTES
    silent_after_s: float = 3.0
    open_timeout_s: float = 2.0
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 1.0
    queue_size: int = 256

    def __post_init__(self) -> None:
        check_field_types(self, "port")
        if not self.url:
            raise DriverConfigError("port url: expected a device path or URL, got ''")
        if not 50 <= self.baudrate <= 4_000_000:
            raise DriverConfigError(f"port baudrate: expected 50..4000000, got {self.baudrate}")
        if not 8 <= self.max_line_bytes <= 65536:
            raise DriverConfigError(
                f"port max_line_bytes: expected 8..65536, got {self.max_line_bytes}"
            )
        for name in ("silent_after_s", "open_timeout_s", "backoff_initial_s", "backoff_max_s"):
            value = getattr(self, name)
            if not value > 0:
                raise DriverConfigError(f"port {name}: expected > 0, got {value}")
        if self.backoff_max_s < self.backoff_initial_s:
            raise DriverConfigError(
                f"port backoff_max_s: expected >= backoff_initial_s ({self.backoff_initial_s}),"
                f" got {self.backoff_max_s}"
            )
        if self.queue_size < 1:
            raise DriverConfigError(f"port queue_size: expected >= 1, got {self.queue_size}")
