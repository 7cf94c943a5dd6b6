"""Never lose more than the flush interval: SIGKILL at random moments, full disks."""

from __future__ import annotations

import json
import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading, read_log

from onboard.cli.main import main as cli_main
from onboard.recorder import MissionEvent, PositionFix, Recorder, RecorderSettings
from onboard.recorder.errors import LogFileError
from onboard.recorder.recover import is_complete, recover

HERE = Path(__file__).parent
ROOT = HERE.parent
FLUSH_S = 1.0
KILLS = 24
PARALLEL = 8


def _spawn(logs: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, str(HERE / "recorder_kill_child.py"), str(logs), str(FLUSH_S), str(_fed(logs))],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )


def _fed(logs: Path) -> Path:
    return logs.with_name(logs.name + ".fed")


def _last_fed(logs: Path) -> tuple[int, int] | None:
    """(number, receipt time) of the last sounding the killed child handed to its recorder."""
    raw = _fed(logs).read_bytes()
    return None if len(raw) < 32 else struct.unpack("<qq", raw[:16])


def _first_fed_mono(logs: Path) -> int:
    return int(struct.unpack("<qq", _fed(logs).read_bytes()[16:32])[1])


@pytest.mark.timeout(120)
def test_sigkill_at_random_moments_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    rng = random.Random(20261214)
    results = []
    for batch in range(KILLS // PARALLEL):
        procs = []
        for i in range(PARALLEL):
            logs = tmp_path / f"kill{batch * PARALLEL + i:02d}"
            logs.mkdir()
            procs.append((logs, _spawn(logs), rng.uniform(0.3, 3.5)))
        started = []
        for logs, p, after_s in procs:
            assert p.stdout is not None
            line = p.stdout.readline()
            assert line.strip() == "READY", p.stderr.read() if p.stderr else ""
            ready = time.monotonic_ns()
            started.append((logs, p, ready, ready + int(after_s * 1e9)))
        for logs, p, ready, kill_at in sorted(started, key=lambda s: s[3]):
            time.sleep(max(0.0, (kill_at - time.monotonic_ns()) / 1e9))
            killed_ns = time.monotonic_ns()
            p.send_signal(signal.SIGKILL)
            p.wait()
            results.append((logs, ready, killed_ns))
    worst_loss_s = 0.0
    for n, (logs, _ready_ns, _killed_ns) in enumerate(results):
        files = sorted(logs.glob("*.mcap"))
        assert files, f"{logs}: no file at all"
        # Half the time the operator recovers by hand, half the daemon does it on start.
        if n % 2:
            for f in files:
                if not is_complete(f):  # 2: a part killed as it was created (see below)
                    assert cli_main(["logs", "recover", str(f)]) in (0, 2)
        else:
            Recorder(RecorderSettings(logs_dir=logs, min_free_bytes=0)).start()
            files = sorted(logs.glob("*.mcap"))  # a part that held nothing is removed
            assert all(is_complete(f) for f in files), [f.name for f in files]
        kept: list[tuple[int, int]] = []  # (number, receipt time) of each sounding on disk
        for f in files:
            if not is_complete(f):
                # Killed as the part was created: not a record in it, nothing to recover
                # (the numbering below finds any sounding that should have been there).
                with pytest.raises(LogFileError, match="nothing to recover"):
                    recover(f)
                continue
            with open(f, "rb") as fh:  # readable with the stock reader, summary and all
                reader = make_reader(fh)
                assert reader.get_summary() is not None
                for _s, _c, m in reader.iter_messages(topics=["/depth"]):
                    d = json.loads(m.data)
                    kept.append((int(d["sentence"].rsplit("k=", 1)[1]), d["t_mono_ns"]))
        kept.sort()
        # The child stamps its soundings, so a busy machine that starves it shifts their
        # times but not their numbers: what was lost is what it handed over and is not here.
        fed = _last_fed(logs)
        assert fed is not None or not kept
        if fed is None:
            continue  # killed before the first sounding
        fed_k, fed_mono = fed
        if not kept:  # killed before the first flush: only allowed that early
            first_mono = _first_fed_mono(logs)
            assert fed_mono - first_mono <= FLUSH_S * 1e9, f"{logs}: nothing recorded"
            continue
        numbers = [k for k, _t in kept]
        assert len(numbers) == len(set(numbers)), "no duplicates"
        # No hole inside what was kept: every sounding from the first to the last kept one ...
        assert numbers == list(range(numbers[0], numbers[-1] + 1)), \
            f"{logs}: soundings missing inside the log: {sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))[:10]}"
        assert numbers[0] == 0, f"{logs}: the first {numbers[0]} soundings are missing"
        assert numbers[-1] <= fed_k
        # ... and what is lost at the end is at most the flush interval of data.
        loss_s = (fed_mono - kept[-1][1]) / 1e9
        worst_loss_s = max(worst_loss_s, loss_s)
        assert loss_s <= FLUSH_S, f"{logs}: lost the last {loss_s:.2f} s ({fed_k - numbers[-1]} soundings)"
    print(f"{len(results)} kills, worst loss {worst_loss_s:.3f} s (flush interval {FLUSH_S} s)")


def _feed(rec: Recorder, clock: FakeClock, seconds: float) -> None:
    for k in range(int(seconds * 10)):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-6, -80.85, 0.0))
        rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0, 0.2, "DPT", sentence="x" * 60))
        rec.tick()


def test_disk_guard_stops_cleanly_raises_an_event_and_never_raises(tmp_path: Path) -> None:
    clock = FakeClock()
    quota = 60_000  # what the disk has for us
    used = lambda: sum(p.stat().st_size for p in tmp_path.glob("*.mcap"))  # noqa: E731
    events: list[MissionEvent] = []
    rec = Recorder(
        RecorderSettings(logs_dir=tmp_path, min_free_bytes=20_000),
        clock=clock, on_event=events.append, free_bytes=lambda _p: quota - used(),
    )
    rec.start()
    rec.start_run("full")
    _feed(rec, clock, 60)  # keeps "running the mission" after the stop: nothing raises
    assert rec.state == "stopped" and "disk nearly full" in rec.stop_reason
    assert [e.kind for e in events if e.kind == "disk_full"] == ["disk_full"]
    (path,) = rec.files
    assert is_complete(path), "stopped cleanly: summary and footer written"
    assert used() <= quota
    evs = [m for _lt, m in read_log(path)["/mission/events"]]
    assert evs[-1]["kind"] == "disk_full", "the event is in the file too"
    assert rec.dropped > 0 and rec.status()["state"] == "stopped"


def test_recording_resumes_in_a_new_part_when_space_returns(tmp_path: Path) -> None:
    clock = FakeClock()
    room = {"quota": 60_000}
    used = lambda: sum(p.stat().st_size for p in tmp_path.glob("*.mcap"))  # noqa: E731
    events: list[MissionEvent] = []
    rec = Recorder(
        RecorderSettings(logs_dir=tmp_path, min_free_bytes=20_000),
        clock=clock, on_event=events.append, free_bytes=lambda _p: room["quota"] - used(),
    )
    rec.start()
    rec.start_run("full")
    _feed(rec, clock, 30)
    assert rec.state == "stopped"
    room["quota"] = 10_000_000  # the crew deleted old logs
    for k in range(20):  # 2 s more of the mission: the recorder looks every second
        mono = clock.monotonic_ns() + 100_000_000
        clock.advance_to(mono)
        rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0, 0.2, "DPT", sentence=str(k)))
        rec.tick()
    assert rec.state == "recording" and rec.stop_reason == ""
    first, second = rec.files
    assert second.name == first.name.replace(".mcap", "_part02.mcap")
    rec.end_run()
    assert is_complete(second) and len(read_log(second)["/depth"]) > 5
    kinds = [m["detail"] for _lt, m in read_log(second)["/mission/events"]]
    assert any("resumed after a full disk" in d for d in kinds), kinds


_FSIZE_CHILD = r"""
import json, resource, signal, sys
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from recorder_helpers import FakeClock, T0_MONO_NS, depth_reading
from onboard.recorder import PositionFix, Recorder, RecorderSettings
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG instead of being killed
resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))
clock = FakeClock(); events = []
rec = Recorder(RecorderSettings(logs_dir=Path(sys.argv[1]), min_free_bytes=0),
               clock=clock, on_event=events.append)
rec.start(); rec.start_run("fsize")
for k in range(3000):
    mono = T0_MONO_NS + k * 100_000_000
    clock.advance_to(mono)
    if k % 2 == 0:
        rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8, -80.85, 0.0))
    rec.record_depth(depth_reading(mono, clock.time_ns(), 3.0, 0.2, "DPT", sentence="x" * 60))
    rec.tick()
print(json.dumps({"state": rec.state, "reason": rec.stop_reason,
                  "events": [e.kind for e in events], "files": [str(p) for p in rec.files]}))
"""


def test_file_size_limit_hit_mid_write_stops_with_an_event_and_recovers(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", _FSIZE_CHILD, str(tmp_path), str(HERE)],
        capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=60,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert "disk_full" in res["events"]
    # Every new part has room under a file-size limit: recording resumed by itself.
    path, *later = map(Path, res["files"])
    assert later and "_part02" in later[0].name, res
    rep = recover(path)
    assert rep.total_messages > 500 and rep.messages["/depth"] > 300
    assert is_complete(path)
