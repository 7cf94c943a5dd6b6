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
from onboard.recorder.recover import is_complete, recover, verify


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    clock = FakeClock()
    # Not compacted: these tests damage the file's many small chunks (as a crash leaves them).
    rec = Recorder(RecorderSettings(logs_dir=d, min_free_bytes=0, flush_interval_s=0.4,
                                    placement=PlacementSettings(max_wait_s=0.2), compact_finished=False),
                   clock=clock)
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


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, bytes(m.data))
                for _s, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def test_truncated_anywhere_recovers_a_readable_prefix(log_file: Path, tmp_path: Path) -> None:
    data = log_file.read_bytes()
    full = _depth_sentences(log_file)
    assert len(full) == 200
    last_count = -1
    cuts = list(range(0, len(data), max(1, len(data) // 150))) + [len(data) - 1]
    for cut in cuts:
        p = tmp_path / "cut.mcap"
        p.unlink(missing_ok=True)
        for old in tmp_path.glob("cut.mcap.orig*"):
            old.unlink()
        p.write_bytes(data[:cut])
        if cut <= 8:  # nothing but (part of) the magic: nothing to recover is an error
            with pytest.raises(LogFileError, match="nothing to recover"):
                recover(p)
            continue
        rep = recover(p)
        assert is_complete(p)
        assert (tmp_path / "cut.mcap.orig").read_bytes() == data[:cut], "the original is kept"
        got = _depth_sentences(p)
        assert got == full[: len(got)], f"cut at {cut}: not a prefix"
        assert len(got) >= last_count, "a longer file never recovers less"
        last_count = len(got)
        assert rep.bytes_kept <= cut and rep.bytes_discarded == cut - rep.bytes_kept
    # Cut just before the summary: everything is there.
    assert last_count == 200


def _verifiable_chunks(original: Path, damaged: bytes) -> tuple[int, set[tuple[int, bytes]]]:
    """Count, with the ``mcap`` library alone, the chunks of ``damaged`` whose CRC still verifies.

    The chunk offsets come from the undamaged original's summary; each chunk is parsed
    from the damaged bytes with mcap's own record reader and CRC check.
    """
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(original, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    good = 0
    messages: set[tuple[int, bytes]] = set()
    for ci in summary.chunk_indexes:
        body = damaged[ci.chunk_start_offset + 9 : ci.chunk_start_offset + ci.chunk_length]
        try:
            records = breakup_chunk(Chunk.read(ReadDataStream(BytesIO(body))), validate_crc=True)
        except Exception:  # whatever a damaged chunk makes the library raise: not verifiable
            continue
        good += 1
        messages |= {(r.log_time, bytes(r.data)) for r in records if isinstance(r, Message)}
    return good, messages


def test_flipped_bits_cost_only_the_chunks_they_hit(log_file: Path, tmp_path: Path) -> None:
    import random

    data = log_file.read_bytes()
    everything = {(t, d): topic for topic, t, d in _messages(log_file)}
    with open(log_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 80, "a log of many chunks"
    kept_total = verifiable_total = 0
    for copy in range(20):
        rng = random.Random(copy)
        damaged = bytearray(data)
        for _ in range(8):
            damaged[rng.randrange(len(damaged))] ^= 1 << rng.randrange(8)
        p = tmp_path / f"flip{copy}.mcap"
        p.write_bytes(bytes(damaged))
        n_ok, verifiable = _verifiable_chunks(log_file, bytes(damaged))
        rep = recover(p)
        assert rep.backup is not None and rep.backup.read_bytes() == bytes(damaged), "the original is kept"
        got = _messages(p)
        kept = {(t, d) for _topic, t, d in got}
        assert verifiable <= kept, f"copy {copy}: lost messages of chunks whose CRC verifies"
        assert kept <= set(everything), f"copy {copy}: kept something that was never recorded"
        assert all(everything[(t, d)] == topic for topic, t, d in got if not topic.startswith("/recovered/"))
        assert rep.chunks >= n_ok
        if n_ok < len(summary.chunk_indexes):
            assert not rep.was_complete and rep.lost, f"copy {copy}: damage reported"
        kept_total += len(kept)
        verifiable_total += len(verifiable)
    print(f"kept {kept_total} messages; {verifiable_total} were in chunks whose CRC verifies")


def test_a_damaged_finished_file_is_not_complete(log_file: Path, tmp_path: Path) -> None:
    data = bytearray(log_file.read_bytes())
    with open(log_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    ci = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data[ci.chunk_start_offset + ci.chunk_length - 3] ^= 0x10  # inside one chunk's data
    p = tmp_path / "bad-crc.mcap"
    p.write_bytes(bytes(data))
    assert is_complete(p), "it was finished ..."
    assert "CRC" in verify(p), "... but it is damaged"
    rep = recover(p)
    assert not rep.was_complete and rep.chunks_lost == 1 and rep.chunks == len(summary.chunk_indexes) - 1
    (span,) = rep.lost
    assert span.exact_times and span.first_ns == ci.message_start_time and span.last_ns == ci.message_end_time
    assert sum(span.topics.values()) > 0 and "/depth" in span.topics, "what was lost, by topic"
    assert "/depth" in rep.summary() and "kept as" in rep.summary()
    assert verify(p) == "" and recover(p).was_complete


def test_force_on_a_complete_file_keeps_the_original(log_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "ok.mcap"
    shutil.copy(log_file, p)
    rep = recover(p, force=True)
    assert rep.backup is not None and rep.backup.read_bytes() == log_file.read_bytes()
    assert _messages(p) == _messages(log_file)


def test_complete_file_is_left_alone_and_garbage_is_refused(log_file: Path, tmp_path: Path) -> None:
    p = tmp_path / "ok.mcap"
    shutil.copy(log_file, p)
    rep = recover(p)
    assert rep.was_complete and rep.written is None and p.read_bytes() == log_file.read_bytes()
    assert not list(tmp_path.glob("*.orig*"))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(LogFileError, match="bad.mcap: not an MCAP file"):
        recover(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFileError, match="empty.mcap: empty file"):
        recover(empty)
    magic = tmp_path / "magic.mcap"
    magic.write_bytes(log_file.read_bytes()[:8])
    with pytest.raises(LogFileError, match="magic.mcap: only the MCAP magic"):
        recover(magic)
    assert empty.read_bytes() == b"" and magic.stat().st_size == 8, "left as they were"


def test_recorder_start_recovers_unfinished_files(log_file: Path, tmp_path: Path) -> None:
    data = log_file.read_bytes()
    (tmp_path / log_file.name).write_bytes(data[: len(data) // 2])
    (tmp_path / "x.mcap.recovering").write_bytes(b"half a rebuilt file")
    reports = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0)).start()
    assert [r.path.name for r in reports] == [log_file.name]
    assert reports[0].messages["/depth"] > 50
    assert is_complete(tmp_path / log_file.name)
    assert not (tmp_path / "x.mcap.recovering").exists()
    # Cut short by a power cut: no backup (nothing verifiable was in the cut tail) ...
    assert not list(tmp_path.glob("*.orig*"))


def test_recorder_start_keeps_the_original_of_a_damaged_file(log_file: Path, tmp_path: Path) -> None:
    data = bytearray(log_file.read_bytes())
    data = data[: len(data) // 2]
    data[len(data) // 2] ^= 0x40  # ... but damage before the cut keeps the original
    (tmp_path / log_file.name).write_bytes(bytes(data))
    (rep,) = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0)).start()
    assert rep.backup is not None and rep.backup.read_bytes() == bytes(data)
    assert rep.backup.name == log_file.name + ".orig"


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


def test_a_damaged_summary_makes_a_file_unfinished(log_file: Path, tmp_path: Path) -> None:
    data = bytearray(log_file.read_bytes())
    data[-8 - 29 - 40] ^= 0x01  # inside the summary (chunk indexes)
    p = tmp_path / log_file.name
    p.write_bytes(bytes(data))
    assert not is_complete(p) and "summary" in verify(p)
    (rep,) = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0)).start()
    assert rep.summary_damaged and not rep.lost and rep.chunks >= 80
    assert rep.backup is not None and rep.backup.read_bytes() == bytes(data)
    assert is_complete(p) and _messages(p) == _messages(log_file), "every message kept"


@pytest.mark.timeout(170)
def test_any_damage_keeps_every_verifiable_chunk_and_nothing_else(log_file: Path) -> None:
    """Property: flipped bits anywhere and a cut anywhere; kept >= verifiable, kept <= recorded."""
    import tempfile

    from hypothesis import given, settings
    from hypothesis import strategies as st

    data = log_file.read_bytes()
    recorded = {(t, d) for _topic, t, d in _messages(log_file)}

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(flips=st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 7)), max_size=40),
           cut=st.one_of(st.none(), st.integers(9, len(data))))
    def check(flips: list[tuple[int, int]], cut: int | None) -> None:
        damaged = bytearray(data)
        for i, b in flips:
            damaged[i] ^= 1 << b
        damaged = damaged[:cut] if cut is not None else damaged
        _n, verifiable = _verifiable_chunks(log_file, bytes(damaged))
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "x.mcap"
            p.write_bytes(bytes(damaged))
            try:
                recover(p)
            except LogFileError:
                assert not verifiable, "refused a file with verifiable chunks"
                return
            kept = {(t, dd) for _topic, t, dd in _messages(p)}
        assert verifiable <= kept and kept <= recorded

    check()


def test_start_removes_parts_that_hold_nothing_and_keeps_everything_else(tmp_path: Path) -> None:
    """A recorder killed as it created a part leaves 0 bytes or the magic alone: nothing
    to recover, and left there it would be "unfinished" for ever. Start-up recovery
    removes exactly those; a file that is not ours, or holds more, is kept."""
    from onboard.recorder.mcapscan import MAGIC

    logs = tmp_path / "logs"
    logs.mkdir()
    empty = {name: logs / name for name in ("a_empty.mcap", "b_magic.mcap", "c_half_magic.mcap")}
    empty["a_empty.mcap"].write_bytes(b"")
    empty["b_magic.mcap"].write_bytes(MAGIC)
    empty["c_half_magic.mcap"].write_bytes(MAGIC[:5])
    foreign = logs / "d_not_mcap.mcap"
    foreign.write_bytes(b"PK\x03\x04 someone's zip file")
    torn = logs / "e_magic_and_a_byte.mcap"
    torn.write_bytes(MAGIC + b"\x01")
    reports = Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0)).start()

    removed = {r.path.name for r in reports if r.removed}
    assert removed == set(empty), removed
    assert not any(p.exists() for p in empty.values())
    assert foreign.read_bytes() == b"PK\x03\x04 someone's zip file"
    assert torn.read_bytes() == MAGIC + b"\x01"
    errors = {r.path.name: r.error for r in reports if not r.removed}
    assert "bad magic" in errors["d_not_mcap.mcap"], errors
    assert "nothing to recover" in errors["e_magic_and_a_byte.mcap"], errors
