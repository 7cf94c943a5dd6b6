"""Files: one per run, idle files, splits by size, names, settings."""

from __future__ import annotations

from pathlib import Path

import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, read_log

from onboard.recorder import PlacementSettings, PositionFix, Recorder, RecorderSettings
from onboard.recorder.errors import RecorderSettingsError
from onboard.recorder.recover import is_complete


def feed(rec: Recorder, clock: FakeClock, start_s: float, seconds: float) -> None:
    for k in range(int(seconds * 10)):
        mono = T0_MONO_NS + round((start_s + k / 10) * 1e9)
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0, 0.2, sentence="s" * 40 + str(k)))
        rec.tick()


def test_idle_file_between_runs_and_one_file_per_run(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, record_idle=True), clock=clock)
    rec.start()
    feed(rec, clock, 0, 2)
    rec.start_run("run-a")
    feed(rec, clock, 2, 3)
    rec.end_run()
    feed(rec, clock, 5, 2)
    rec.close()
    names = [p.name for p in rec.files]
    assert names == ["20261214T010000Z_idle.mcap", "20261214T010001Z_run-a.mcap",
                     "20261214T010004Z_idle.mcap"]
    assert all(is_complete(p) for p in rec.files)
    counts = [len(read_log(p)["/depth"]) for p in rec.files]
    assert sum(counts) == 70 and counts[1] == 30


def test_nothing_is_written_between_runs_without_idle_recording(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    feed(rec, clock, 0, 1)
    assert rec.files == [] and rec.dropped > 0 and not list(tmp_path.iterdir())
    rec.start_run("r1")
    feed(rec, clock, 1, 1)
    rec.end_run()
    assert len(rec.files) == 1


def test_split_at_the_size_limit_loses_nothing(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, split_bytes=64 * 1024,
                                    compression="none"), clock=clock)
    rec.start()
    rec.start_run("big", b"{}")
    feed(rec, clock, 0, 60)
    rec.end_run()
    assert len(rec.files) >= 3
    assert rec.files[1].name.endswith("_big_part02.mcap")
    for p in rec.files:
        assert is_complete(p) and p.stat().st_size < 64 * 1024 + 16 * 1024
    sentences = [m["sentence"] for p in rec.files for _lt, m in read_log(p)["/depth"]]
    assert len(sentences) == 600 and len(set(sentences)) == 600


def test_bad_settings_and_run_ids_are_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(RecorderSettingsError, match=r"flush_interval_s: expected 0.1..60 s, got 0"):
        RecorderSettings(logs_dir=tmp_path, flush_interval_s=0)
    with pytest.raises(RecorderSettingsError, match=r"placement.max_wait_s"):
        RecorderSettings(logs_dir=tmp_path, placement=PlacementSettings(max_wait_s=0.9))
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=FakeClock())
    with pytest.raises(ValueError, match="run id '../x'"):
        rec.start_run("../x")
