"""The executor's configuration: a typed, validated model.

The daemon reads the ``[executor]`` table of its TOML config and calls
:meth:`ExecutorConfig.from_mapping`; unknown keys and bad values are rejected
at start-up (``ConfigError``, exit code 2), naming the key and the value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from onboard.common.errors import ConfigError

PAUSE_MODES = ("loiter", "hold")
ABORT_MODES = ("rtl", "hold", "smart_rtl")
ARM_POLICIES = ("daemon", "operator")
LINK_REGAINED_POLICIES = ("continue", "pause")


def _bad(problem: str) -> ConfigError:
    """The daemon's one ``ConfigError``, for one ``executor.<key>: ...`` problem."""
    return ConfigError([problem], "executor")


@dataclass(frozen=True, slots=True)
class ExecutorConfig:
    data_dir: Path = Path("/var/lib/riverine")
    pause_mode: str = "loiter"
    """How "pause" holds the boat: LOITER holds position against the current; HOLD drifts."""
    abort_mode: str = "rtl"
    arm: str = "daemon"
    """"daemon": the daemon arms; "operator": start waits for the operator to arm."""
    operator_arm_timeout_s: float = 120.0
    min_battery_pct: float = 30.0
    preflight_wait_s: float = 5.0
    """How long ``start`` waits for telemetry it has not seen yet (fix, home, battery)."""
    ready_wait_s: float = 30.0
    """How long ``start`` waits for the autopilot to say it is ready (EKF position,
    pre-arm checks) before refusing with the autopilot's reason."""
    min_free_disk_mb: float = 200.0
    max_mission_items: int = 724
    """ArduPilot's mission capacity including home; 724 fits 16 KiB of storage."""
    water_tolerance_m: float = 0.5
    resume_rewind_m: float = 15.0
    upload_geofence: bool = False
    verify_upload: bool = True
    verify_on_attach: bool = True
    persist_interval_s: float = 2.0
    mode_settle_s: float = 3.0
    """After the daemon commands a mode, how long a different reported mode is not an override."""
    mode_command_timeout_s: float = 5.0
    on_link_regained: str = "continue"
    """After a link loss the autopilot carries on; on reconnect "continue" re-attaches,
    "pause" re-attaches and pauses until the operator resumes."""

    def __post_init__(self) -> None:
        def choice(name: str, allowed: tuple[str, ...]) -> None:
            v = getattr(self, name)
            if v not in allowed:
                raise _bad(f"executor.{name}: expected one of {list(allowed)}, got {v!r}")

        choice("pause_mode", PAUSE_MODES)
        choice("abort_mode", ABORT_MODES)
        choice("arm", ARM_POLICIES)
        choice("on_link_regained", LINK_REGAINED_POLICIES)
        for name in (
            "operator_arm_timeout_s",
            "preflight_wait_s",
            "ready_wait_s",
            "min_free_disk_mb",
            "water_tolerance_m",
            "resume_rewind_m",
            "persist_interval_s",
            "mode_settle_s",
            "mode_command_timeout_s",
        ):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
                raise _bad(f"executor.{name}: expected a number >= 0, got {v!r}")
        if not 0 <= self.min_battery_pct <= 100:
            raise _bad(f"executor.min_battery_pct: expected 0..100, got {self.min_battery_pct!r}")
        if not isinstance(self.max_mission_items, int) or self.max_mission_items < 2:
            raise _bad(
                f"executor.max_mission_items: expected an integer >= 2, got {self.max_mission_items!r}"
            )

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], **overrides: Any) -> ExecutorConfig:
        known = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for key, value in {**table, **overrides}.items():
            if key not in known:
                raise _bad(f"executor.{key}: unknown setting (value {value!r})")
            values[key] = Path(value) if key == "data_dir" else value
        try:
            return cls(**values)
        except TypeError as err:
            raise _bad(f"executor: {err}") from err
