"""A finished MCAP file is rewritten in large chunks, never at the cost of data.

A chunk closes at every flush while a file is recorded (the loss promise), so at
survey rates a file is thousands of ~4 kB chunks and the MCAP doctor advises
against it (SMALL_CHUNKS). Once finished it is compacted (compact.py): these
tests read the files back with the ``mcap`` reader, count independently, and
check that a compaction that cannot finish leaves the original as it was.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, mcap_doctor, tick_until

from onboard.recorder import PositionFix, Recorder, RecorderSettings, VehicleState
from onboard.recorder.compact import COMPACT_SUFFIX, chunk_sizes, compact

MS = 1_000_000


def _record(logs: Path, seconds: int, compact_finished: bool) -> tuple[Recorder, Path]:
    """A survey at real rates: 5 Hz fixes, 10 Hz soundings, 1 Hz state."""
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0, compact_finished=compact_finished),
                   clock=clock)
    rec.start()
    rec.start_run("compact", b'{"fileType": "Plan", "note": "the plan is attached"}')
    nxt = T0_MONO_NS
    for k in range(seconds * 20):
        t = T0_MONO_NS + k * 50 * MS
        nxt = tick_until(rec, clock, nxt, t)
        if k % 4 == 0:
            rec.record_fix(PositionFix(t, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0,
                                       time_boot_ms=(t - 15 * MS) // MS))
        if k % 2 == 0:
            rec.record_depth(depth_reading(t, clock.time_ns(), 3.0 + k % 5, 0.2, "DPT", "SD",
                                          f"$SDDPT,3.0,0.2 k={k}", latency_s=0.12))
        if k % 20 == 0:
            rec.record_vehicle_state(VehicleState(t, clock.time_ns(), "AUTO", True, 12.0 - k * 1e-4,
                                                  80.0, 3, 12, 0.8))
    rec.end_run()
    return rec, rec.files[0]


def _contents(path: Path) -> dict[str, Any]:
    """Everything a reader gets from the file, read with the ``mcap`` reader (CRCs checked)."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        assert summary is not None
        messages = [(ch.topic, sc.name if sc else "", m.log_time, m.publish_time, m.sequence, m.data)
                    for sc, ch, m in r.iter_messages(log_time_order=False)]
        attachments = [(a.name, a.media_type, a.log_time, a.data) for a in r.iter_attachments()]
        metadata = [(md.name, md.metadata) for md in r.iter_metadata()]
        header = r.get_header()
    return {"messages": messages, "attachments": attachments, "metadata": metadata,
            "profile": header.profile,
            "channels": sorted((c.topic, c.message_encoding) for c in summary.channels.values()),
            "schemas": sorted((s.name, s.encoding, s.data) for s in summary.schemas.values())}


@pytest.mark.timeout(120)
def test_compaction_keeps_every_message_and_passes_the_doctor(tmp_path: Path) -> None:
    _rec, path = _record(tmp_path / "logs", 120, compact_finished=False)
    before = _contents(path)
    n_chunks = len(chunk_sizes(path))
    assert n_chunks > 100, "recorded as it is on the boat: a chunk per flush"
    _summary, findings = mcap_doctor(path)
    assert [f["code"] for f in findings] == ["SMALL_CHUNKS"], "the doctor does see small chunks"

    rep = compact(path, min_free_bytes=0)

    assert rep.action == "compacted", rep.describe()
    after = _contents(path)
    assert after == before  # every message, in order, with its times, sequence and bytes
    counts: dict[str, int] = {}
    for topic, *_ in after["messages"]:
        counts[topic] = counts.get(topic, 0) + 1
    assert counts["/gps/fix"] == 120 * 5 and counts["/depth"] >= 120 * 10 - 5
    assert after["attachments"][0][0] == "plan.plan" and b"the plan is attached" in after["attachments"][0][3]
    assert len(chunk_sizes(path)) <= 3 < n_chunks
    summary, findings = mcap_doctor(path)
    assert summary["complete"] and summary["messages"] == len(before["messages"])
    assert findings == [], findings[:3]
    assert not list(path.parent.glob("*" + COMPACT_SUFFIX))
    assert compact(path, min_free_bytes=0).action == "skipped"  # once is enough


@pytest.mark.timeout(120)
def test_the_recorder_compacts_each_finished_file(tmp_path: Path) -> None:
    rec, path = _record(tmp_path / "logs", 60, compact_finished=True)
    assert rec.compactor is not None and rec.compactor.wait_idle(60)
    rec.close()
    assert [r.action for r in rec.compactor.reports] == ["compacted"], rec.compactor.reports
    summary, findings = mcap_doctor(path)
    assert summary["complete"] and findings == [], findings[:3]


@pytest.mark.timeout(120)
def test_an_interrupted_compaction_leaves_the_original_intact(tmp_path: Path) -> None:
    _rec, path = _record(tmp_path / "logs", 60, compact_finished=False)
    original = path.read_bytes()
    asked = 0

    def stop() -> bool:  # the daemon's SIGTERM, half-way through the copy
        nonlocal asked
        asked += 1
        return asked > 30

    rep = compact(path, min_free_bytes=0, stop=stop)

    assert rep.action == "interrupted", rep.describe()
    assert asked > 30
    assert path.read_bytes() == original
    assert not list(path.parent.glob("*" + COMPACT_SUFFIX))


@pytest.mark.timeout(120)
def test_a_copy_left_by_a_crash_is_removed_and_the_next_start_compacts(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    _rec, path = _record(logs, 60, compact_finished=False)
    before = _contents(path)
    stale = path.with_name(path.name + COMPACT_SUFFIX)
    stale.write_bytes(path.read_bytes()[: 5000])  # a crash (power cut) mid-copy
    rec = Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0))
    assert rec.start() == []  # nothing to recover: the file was finished
    assert not stale.exists()
    assert rec.compactor is not None and rec.compactor.wait_idle(60)
    rec.close()
    assert [r.action for r in rec.compactor.reports] == ["compacted"]
    assert _contents(path) == before and len(chunk_sizes(path)) <= 2


@pytest.mark.timeout(120)
def test_without_room_for_the_copy_the_file_is_left_as_it_is(tmp_path: Path) -> None:
    _rec, path = _record(tmp_path / "logs", 60, compact_finished=False)
    original = path.read_bytes()
    margin = 200 * 2**20

    rep = compact(path, min_free_bytes=margin, free_bytes=lambda _p: len(original) + margin - 1)

    assert rep.action == "skipped" and "not enough room" in rep.reason, rep.describe()
    assert path.read_bytes() == original
    assert not list(path.parent.glob("*" + COMPACT_SUFFIX))


_FULL_DISK_CHILD = """
import resource, signal, sys
from pathlib import Path
from onboard.recorder.compact import compact
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
rep = compact(Path(sys.argv[1]), min_free_bytes=0)
print(rep.action, rep.reason)
"""


@pytest.mark.timeout(120)
def test_a_disk_that_fills_during_the_copy_keeps_the_original(tmp_path: Path) -> None:
    """The disk fills mid-copy (a file-size limit makes the kernel refuse the writes)."""
    _rec, path = _record(tmp_path / "logs", 60, compact_finished=False)
    original = path.read_bytes()

    out = subprocess.run([sys.executable, "-c", _FULL_DISK_CHILD, str(path)], capture_output=True,
                         text=True, timeout=100, check=False)

    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("failed") and "the original is kept" in out.stdout, out.stdout
    assert path.read_bytes() == original
    assert not list(path.parent.glob("*" + COMPACT_SUFFIX))


@pytest.mark.timeout(120)
def test_shutdown_does_not_wait_for_a_compaction(tmp_path: Path) -> None:
    """The daemon's SIGTERM: ``close`` with no time to spare stops the compaction at once."""
    from onboard.recorder.compact import Compactor

    _rec, path = _record(tmp_path / "logs", 60, compact_finished=False)
    original = path.read_bytes()
    c = Compactor(min_free_bytes=0)
    c.submit(path)
    c.close(wait_s=0)

    assert c.wait_idle(30)
    assert [r.action for r in c.reports] == ["interrupted"], c.reports
    assert path.read_bytes() == original
    assert not list(path.parent.glob("*" + COMPACT_SUFFIX))


@pytest.mark.timeout(120)
def test_the_demo_compacts_what_the_shutdown_left(tmp_path: Path) -> None:
    """`riverine demo` has no next start: what the daemon's shutdown could not compact
    (its nice-19 child gets ~10 s; cut off in 2 of 4 runs on a loaded machine) it
    compacts itself, every message kept, and a file already compacted is left alone."""
    from onboard.cli.demo import finish_compaction

    _rec, path = _record(tmp_path / "logs", 60, compact_finished=False)
    before = _contents(path)
    assert any(f["code"] == "SMALL_CHUNKS" for f in mcap_doctor(path)[1])
    finish_compaction(tmp_path / "logs")
    assert _contents(path) == before
    assert mcap_doctor(path)[1] == []
    compacted = path.read_bytes()
    finish_compaction(tmp_path / "logs")  # again: nothing to do
    assert path.read_bytes() == compacted
