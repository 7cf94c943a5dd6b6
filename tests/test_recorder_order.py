"""Every MCAP file is written in ``log_time`` order and passes the MCAP doctor.

Soundings reach the file only when their later fix has arrived (up to
``placement.max_wait_s`` after them), the vehicle state is repeated from the last
one received, the daemon's tasks deliver events a few milliseconds apart: without
the sink's reorder window each of these lands behind newer messages.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, mcap_doctor, tick_until

from onboard.recorder import (
    MissionEvent,
    PositionFix,
    Recorder,
    RecorderSettings,
    VehicleState,
)

MS = 1_000_000


def _survey(logs: Path, seconds: int = 20) -> tuple[Recorder, Path]:
    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0, flush_interval_s=1.0),
                   clock=clock)
    rec.start()
    rec.start_run("order", b'{"fileType": "Plan"}')
    nxt = T0_MONO_NS
    for k in range(seconds * 20):  # a 50 ms step
        t = T0_MONO_NS + k * 50 * MS
        nxt = tick_until(rec, clock, nxt, t)
        stalled = k % 100 in range(60, 70)  # a 0.5 s stall of the position stream
        if k % 4 == 0 and not stalled:
            # 5 Hz fixes, timed by the autopilot 15 ms before they arrive
            rec.record_fix(PositionFix(t, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0,
                                       time_boot_ms=(t - 15 * MS) // MS))
        if k % 2 == 0:  # 10 Hz soundings, 120 ms sounder latency
            rec.record_depth(depth_reading(t, clock.time_ns(), 3.0, 0.2, "DPT", "SD",
                                          f"$SDDPT,3.0,0.2 k={k}", latency_s=0.12))
        if k % 7 == 0:  # the same state again and again: repeated by the tick once a second
            rec.record_vehicle_state(VehicleState(t, clock.time_ns(), "AUTO", True, 12.0, 80.0,
                                                  3, 12, 0.8))
        if k % 30 == 0:  # an event made 5 ms ago by another task
            rec.record_event(MissionEvent(t - 5 * MS, clock.time_ns() - 5 * MS, "item_reached",
                                          "reached", k // 30))
    rec.end_run()
    # The finished file is rewritten in large chunks (compact.py) by a worker thread.
    assert rec.compactor is not None and rec.compactor.wait_idle(60)
    return rec, rec.files[0]


@pytest.mark.timeout(120)
def test_a_survey_recording_is_in_log_time_order_and_passes_the_doctor(tmp_path: Path) -> None:
    rec, path = _survey(tmp_path)
    with open(path, "rb") as f:
        rows = [(ch.topic, m.log_time, m.publish_time)
                for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    topics = {t for t, _, _ in rows}
    assert {"/gps/fix", "/depth", "/vehicle/state", "/mission/events"} <= topics
    late = [(i, t) for i, (t, lt, _) in enumerate(rows) if i and lt < rows[i - 1][1]]
    assert not late, f"{len(late)} of {len(rows)} messages written out of log_time order"
    # Nothing was bent to get there: each message keeps its own time.
    bent = [(t, (lt - pt) / 1e9) for t, lt, pt in rows if lt != pt]
    assert not bent, f"log_time moved for {len(bent)} messages, e.g. {bent[:3]}"
    summary, findings = mcap_doctor(path)
    assert summary["complete"] and summary["messages"] == len(rows)
    # Not even the advisory SMALL_CHUNKS: a chunk closes at every flush while the file
    # is recorded (the loss promise), but the finished file is compacted.
    assert findings == [], f"{len(findings)} doctor findings, e.g. {findings[:3]}"


@pytest.mark.timeout(60)
def test_the_doctor_does_find_out_of_order_messages(tmp_path: Path) -> None:
    """The check above can fail: a file written out of order has findings."""
    from mcap.writer import Writer

    path = tmp_path / "unordered.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        for t in (3, 1, 2):
            w.add_message(cid, log_time=t * 10**9, data=b"{}", publish_time=t * 10**9)
        w.finish()  # type: ignore[no-untyped-call]
    _summary, findings = mcap_doctor(path)
    assert {f["code"] for f in findings} >= {"NON_MONOTONIC_LOG_TIME"}


@pytest.mark.timeout(120)
def test_the_reorder_window_keeps_the_loss_promise_through_a_fix_stall(tmp_path: Path) -> None:
    """While soundings wait for a fix that does not come, everything waits with them, but
    only up to ``max_wait_s``: a power cut at any tick loses at most the flush interval."""
    from onboard.recorder.recover import recover

    clock = FakeClock()
    rec = Recorder(RecorderSettings(logs_dir=tmp_path / "logs", min_free_bytes=0,
                                    flush_interval_s=1.0), clock=clock)
    rec.start()
    rec.start_run("stall")
    made: list[int] = []  # receipt times of every sounding
    worst_s = 0.0
    for k in range(200):  # 10 s at 50 ms; fixes stop for good after 3 s
        t = T0_MONO_NS + k * 50 * MS
        clock.advance_to(t)
        if k % 4 == 0 and k < 60:
            rec.record_fix(PositionFix(t, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0,
                                       time_boot_ms=t // MS))
        if k % 2 == 0:
            rec.record_depth(depth_reading(t, clock.time_ns(), 3.0, 0.2, "DPT", "SD",
                                          f"$SDDPT,3.0,0.2 k={k}", latency_s=0.12))
            made.append(t)
        rec.tick()
        if k % 5 == 4:  # a power cut now: what would be on disk?
            cut = tmp_path / f"cut{k}.mcap"
            assert rec.path is not None
            cut.write_bytes(rec.path.read_bytes())
            recover(cut)
            with open(cut, "rb") as f:
                kept = {json.loads(m.data)["t_mono_ns"] for _s, _c, m in
                        make_reader(f).iter_messages(topics=["/depth"], log_time_order=False)}
            lost = [m for m in made if m not in kept]
            if lost:
                worst_s = max(worst_s, (t - min(lost)) / 1e9)
    rec.end_run()
    print(f"worst loss at a power cut: {worst_s:.2f} s")
    assert worst_s <= 1.0, f"a power cut would lose soundings {worst_s:.2f} s old"
