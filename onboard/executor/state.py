"""The executor's persisted record of a mission run, written atomically.

One JSON file, ``<data_dir>/executor/mission.json``, plus a copy of the plan it
refers to (``current.plan``), so a restarted daemon can re-attach even if the
original plan file has moved. Writes go through ``drivers.shared.fileio.atomic_write`` (temporary file in the same
directory, fsync, rename, fsync of the directory): after a power cut the record
is either the old one or the new one, never half.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from drivers.shared.fileio import OutputError, atomic_write, is_disk_full

log = logging.getLogger(__name__)

RECORD_VERSION = 1


@dataclass(slots=True)
class MissionRecord:
    """Where the mission stands, as far as the executor knows."""

    plan_sha256: str
    plan_source: str
    n_items: int
    run_id: str
    state: str = "loaded"
    current_index: int | None = None
    reached_index: int = -1
    along_m: float = 0.0
    """Distance along the plan's path of the last on-mission position."""
    last_lat: float | None = None
    last_lon: float | None = None
    uploaded: bool = False
    resume_index: int | None = None
    leg: int = 0
    """The plan's leg on the autopilot (its seq 1 is the leg's first item); 0 for a plan that fits."""
    updated_utc_ns: int = 0
    version: int = RECORD_VERSION

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MissionRecord:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


class StateStore:
    """Reads and writes the mission record and the plan copy under ``<data_dir>/executor``.

    Saving the record never raises: a full disk (or any write error) must not stop
    the executor following the autopilot. The newest record stays in memory
    (``pending``), the next ``save`` — the executor saves every few seconds while
    the boat moves — tries again, and ``problem`` says what is wrong until a write
    succeeds.
    """

    def __init__(self, data_dir: Path) -> None:
        self.dir = Path(data_dir) / "executor"
        self.record_path = self.dir / "mission.json"
        self.plan_path = self.dir / "current.plan"
        self.problem: str | None = None
        self.disk_full = False
        self.pending: MissionRecord | None = None
        self.failed_writes = 0

    def save(self, record: MissionRecord) -> bool:
        """Write the record; False (record kept in ``pending``) if the disk refused."""
        try:
            atomic_write(self.record_path, record.to_json().encode("utf-8"), make_dirs=True)
        except OutputError as err:
            self.pending = record
            self.failed_writes += 1
            self.disk_full = is_disk_full(err)
            first = self.problem is None
            self.problem = str(err)
            log.log(logging.WARNING if first else logging.DEBUG,
                    "mission record not saved (kept in memory, retried): %s", self.problem)
            return False
        if self.problem is not None:
            log.info("mission record saved again after %d failed write(s)", self.failed_writes)
        self.problem = None
        self.disk_full = False
        self.pending = None
        self.failed_writes = 0
        return True

    def save_plan(self, text: str) -> None:
        atomic_write(self.plan_path, text.encode("utf-8"), make_dirs=True)

    def load(self) -> MissionRecord | None:
        """The last record, or ``None`` if there is none or it is unreadable (a bug or disk fault)."""
        try:
            d = json.loads(self.record_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return None
        if not isinstance(d, dict) or d.get("version") != RECORD_VERSION:
            return None
        try:
            return MissionRecord.from_dict(d)
        except TypeError:
            return None

    def clear(self) -> None:
        self.record_path.unlink(missing_ok=True)
