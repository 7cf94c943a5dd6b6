"""``recover``: truncated files at any byte, flipped bytes, empty files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading

from onboard.recorder import PlacementSettings, PositionFix, Recorder, RecorderSettings
from onboard.recorder.errors import FileBusyError, LogFileError
from onboard.recorder.recover import is_complete, recover


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=d, min_free_bytes=0, flush_interval_s=0.4,
                                    placement=PlacementSettings(max_wait_s=0.2)), clock=clock)
    rec.start()
    rec.start_run("trunc", b'{"fileType": "Plan"}')
    for k in range(200):  # 20 s: ~100 small chunks
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0 + k / 1000, 0.2, "DPT", sentence=str(k)))
        rec.tick()
    rec.end_run()
    return rec.files[0]


def _depth_sentences(path: Path) -> list[str]:
    with open(path, "rb") as f:
        return [json.loads(m.data)["sentence"]
                for _s, _c, m in make_reader(f).iter_messages(topics=["/depth"], log_time_order=False)]


def test_truncated_anywhere_recovers_a_readable_prefix(log_file: Path, tmp_path: Path) -> None:
    data = log_file.read_bytes()
    full = _depth_sentences(log_file)
    assert len(full) == 200
    last_count = -1
    cuts = list(range(0, len(data), max(1, len(data) // 150))) + [len(data) - 1]
    for cut in cuts:
        p = tmp_path / "cut.mcap"
        p.write_bytes(data[:cut])
        rep = recover(p)
        assert is_complete(p)
        got = _depth_sentences(p)
        assert got == full[: len(got)], f"cut at {cut}: not a prefix"
        assert len(got) >= last_count, "a longer file never recovers less"
        last_count = len(got)
        assert rep.bytes_kept <= cut and rep.bytes_discarded == cut - rep.bytes_kept
    # Cut just before the summary: everything is there.
    assert last_count == 200


def _chunk_after(data: bytearray, pos: int) -> int:
    """Offset of the first Chunk record (opcode 0x06) that starts at or after ``pos``."""
    off = 8  # magic
    while off + 9 <= len(data):
        length = int.from_bytes(data[off + 1:off + 9], "little")
        if data[off] == 0x06 and off >= pos:
            return off
        off += 9 + length
    raise AssertionError("no chunk after the middle")


def test_a_corrupt_chunk_ends_the_readable_part(log_file: Path, tmp_path: Path) -> None:
    data = bytearray(log_file.read_bytes())
    data = data[: len(data) * 2 // 3]  # truncated, and ...
    data[_chunk_after(data, len(data) // 2) + 60] ^= 0xFF  # ... a flipped byte in a chunk's data
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(data))
    rep = recover(p)
    got = _depth_sentences(p)
    assert 0 < len(got) < 120 and got == [str(k) for k in range(len(got))]
    assert rep.error


def test_complete_file_is_left_alone_and_garbage_is_refused(log_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "ok.mcap"
    shutil.copy(log_file, p)
    rep = recover(p)
    assert rep.was_complete and rep.written is None and p.read_bytes() == log_file.read_bytes()
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(LogFileError, match="bad.mcap: not an MCAP file"):
        recover(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    rep = recover(empty)
    assert rep.total_messages == 0 and is_complete(empty)


def test_recorder_start_recovers_unfinished_files(log_file: Path, tmp_path: Path) -> None:
    data = log_file.read_bytes()
    (tmp_path / log_file.name).write_bytes(data[: len(data) // 2])
    (tmp_path / "x.mcap.recovering").write_bytes(b"half a rebuilt file")
    reports = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0)).start()
    assert [r.path.name for r in reports] == [log_file.name]
    assert reports[0].messages["/depth"] > 50
    assert is_complete(tmp_path / log_file.name)
    assert not (tmp_path / "x.mcap.recovering").exists()


def test_the_file_being_recorded_is_not_recovered_under_the_recorder(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    path = rec.start_run("live")
    assert path is not None and not is_complete(path)
    with pytest.raises(FileBusyError, match="being recorded right now"):
        recover(path)
    assert Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0)).start() == []
    rec.end_run()
    assert is_complete(path)
