"""The daemon's configuration as the executor's tests give it (not a test module).

The executor reads ``[executor]``, ``[data]`` (where its record lives, the free
space it needs) and ``[mission]`` (pause and abort modes, who arms) of the one
``onboard.common.config.Config``. The tests' default: the executor arms by itself (as
``python -m onboard.executor`` does) and 1 MB free is enough.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from onboard.common.config import Config, DataConfig, ExecutorSection, MissionConfig


def executor_config(data_dir: Path, *, pause: Literal["loiter", "hold"] = "loiter",
                    abort: Literal["rtl", "smart_rtl", "hold"] = "rtl",
                    arming: Literal["operator", "daemon"] = "daemon", min_free_mb: int = 1,
                    base: Config | None = None, **executor: Any) -> Config:
    """``base`` (default: the defaults) with these ``[data]``, ``[mission]`` and ``[executor]`` settings."""
    base = base or Config()
    return replace(base, data=DataConfig(dir=str(data_dir), min_free_mb=min_free_mb),
                   mission=MissionConfig(pause=pause, abort=abort, arming=arming),
                   executor=ExecutorSection(**executor))
