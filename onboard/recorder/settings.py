"""The recorder's settings (the daemon builds them from its configuration)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from onboard import __version__
from onboard.recorder.clock import ClockPolicy
from onboard.recorder.compact import SHUTDOWN_WAIT_S
from onboard.recorder.errors import RecorderSettingsError
from onboard.recorder.placement import PlacementSettings

MiB = 1024 * 1024


@dataclass(frozen=True, slots=True)
class RecorderSettings:
    """What the recorder needs; the daemon builds it from its configuration."""

    logs_dir: Path
    boat_id: str = "riverine"
    software: str = f"riverine {__version__}"
    config_json: str = "{}"  # the daemon's configuration, recorded in the metadata
    flush_interval_s: float = 1.0  # data older than this is on disk (fsynced)
    chunk_size_bytes: int = 256 * 1024  # upper bound; chunks close at each flush anyway
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    split_bytes: int = 512 * MiB
    split_s: float = 3600.0
    min_free_bytes: int = 200 * MiB  # stop writing below this much free space
    record_idle: bool = False  # also record between missions, into "<stamp>_idle.mcap"
    # Rewrite each finished file in ~1 MiB chunks (a worker thread; see compact.py).
    compact_finished: bool = True
    compact_shutdown_wait_s: float = SHUTDOWN_WAIT_S  # close() lets it finish this long
    clock_policy: ClockPolicy = "auto"
    clock_split_threshold_s: float = 2.0
    state_interval_s: float = 1.0
    track_interval_s: float = 5.0
    track_max_points: int = 2000
    track_min_step_m: float = 0.5
    placement: PlacementSettings = field(default_factory=PlacementSettings)
    #: The boat's sensor geometry and correction settings (docs/contracts.md), written as
    #: the ``riverine.survey_setup`` metadata record of every file; values JSON-encoded.
    survey_setup: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = []

        def need(ok: bool, name: str, expected: str) -> None:
            if not ok:
                problems.append(f"{name}: expected {expected}, got {getattr(self, name, None)!r}")

        need(0.1 <= self.flush_interval_s <= 60, "flush_interval_s", "0.1..60 s")
        need(self.chunk_size_bytes >= 1024, "chunk_size_bytes", ">= 1024")
        need(self.compression in ("zstd", "lz4", "none"), "compression", "zstd, lz4 or none")
        need(self.split_bytes >= 64 * 1024, "split_bytes", ">= 65536")
        need(self.split_s >= 1, "split_s", ">= 1 s")
        need(self.min_free_bytes >= 0, "min_free_bytes", ">= 0")
        need(self.clock_policy in ("auto", "system", "gps"), "clock_policy", "auto, system or gps")
        need(self.clock_split_threshold_s >= 0.5, "clock_split_threshold_s", ">= 0.5 s")
        need(self.state_interval_s > 0, "state_interval_s", "> 0")
        need(self.track_interval_s > 0, "track_interval_s", "> 0")
        need(self.track_max_points >= 2, "track_max_points", ">= 2")
        wait = self.placement.max_wait_s
        if not 0 <= wait <= self.flush_interval_s / 2:
            # A sounding waiting for its fix is in memory only: the wait and the flush
            # together must stay within the promised interval.
            problems.append(
                f"placement.max_wait_s: expected 0..flush_interval_s/2 "
                f"({self.flush_interval_s / 2:g} s), got {wait!r}"
            )
        if problems:
            raise RecorderSettingsError("recorder settings: " + "; ".join(problems))
