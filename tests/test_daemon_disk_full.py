"""A full disk mid-mission is a state, not a crash (the real daemon, CLI and simulator).

The disk fills while the boat surveys: ``riverine status`` must say "disk full —
not recording" (sentence and health) within seconds, go on following the mission
to its end, and the recording must resume by itself in a new part once there is
room again. Two ways to fill the disk, the same test:

- ``tmpfs``: the data directory is a real 2 MB tmpfs and a filler file takes the
  last byte (real ENOSPC). Needs root (``mount``); skipped with the reason where
  mounting is not permitted.
- ``rlimit``: for everyone else, the daemon's RLIMIT_FSIZE is set to 0 from outside
  (``prlimit``, same user): every write to a regular file then fails with EFBIG,
  which the kernel reports exactly like a full quota — a fault injected at the file
  layer, no mock. Raising the limit again is "space returns".
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_daemon_mission_e2e import Daemon, start_sim_and_config

from onboard.recorder.catalog import describe, iter_topic

SPEEDUP = 12.0
DISK_FULL = "disk full \N{EM DASH} not recording"


class Tmpfs:
    """The data directory on a 2 MB tmpfs; ``fill`` takes every free byte."""

    name = "tmpfs"

    def __init__(self, data: Path) -> None:
        self.data = data
        self.filler = data / "filler.bin"
        data.mkdir(parents=True)
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root; the rlimit variant covers this case")
        out = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(data)],
                             capture_output=True, text=True, check=False)
        if out.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {out.stderr.strip() or out.returncode}")

    def fill(self, _pid: int) -> None:
        with open(self.filler, "wb", buffering=0) as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
            except OSError as err:
                assert err.errno == errno.ENOSPC, err
        assert shutil.disk_usage(self.data).free < 8192

    def free(self, _pid: int) -> None:
        self.filler.unlink()

    def close(self) -> None:
        subprocess.run(["umount", "-l", str(self.data)], check=False)


class Rlimit:
    """The daemon's RLIMIT_FSIZE set to 0 from outside: every file write fails (EFBIG)."""

    name = "rlimit"

    def __init__(self, data: Path) -> None:
        self.data = data
        if not hasattr(resource, "prlimit"):
            pytest.skip("resource.prlimit is Linux-only")

    def fill(self, pid: int) -> None:
        _soft, hard = resource.prlimit(pid, resource.RLIMIT_FSIZE)
        resource.prlimit(pid, resource.RLIMIT_FSIZE, (0, hard))

    def free(self, pid: int) -> None:
        _soft, hard = resource.prlimit(pid, resource.RLIMIT_FSIZE)
        resource.prlimit(pid, resource.RLIMIT_FSIZE, (hard, hard))

    def close(self) -> None:
        pass


@pytest.fixture(params=[Tmpfs, Rlimit], ids=["tmpfs", "rlimit"])
def fault(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Tmpfs | Rlimit]:
    f = request.param(tmp_path / "data")
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def rig(tmp_path: Path, fault: Tmpfs | Rlimit) -> Iterator[tuple[Any, Path, Path]]:
    sim, cfg, plan_path = start_sim_and_config(tmp_path, SPEEDUP)
    assert fault.data == tmp_path / "data"
    # A 2 MB disk: no reserve (the recorder writes until the kernel says no).
    cfg.write_text(cfg.read_text().replace("min_free_mb = 50", "min_free_mb = 0"))
    try:
        yield sim, cfg, plan_path
    finally:
        sim.stop()


def _disk_full(st: dict[str, Any]) -> bool:
    return DISK_FULL in st["sentence"] and st["health"]["ok"] is False \
        and st["health"]["detail"] == DISK_FULL


@pytest.mark.timeout(170)
def test_disk_full_mid_mission_is_reported_followed_and_recording_resumes(
        rig: tuple[Any, Path, Path], fault: Tmpfs | Rlimit, tmp_path: Path) -> None:
    sim, cfg, plan_path = rig
    d = Daemon(tmp_path, cfg)
    figures: dict[str, float] = {}
    try:
        assert d.cli("mission", "load", str(plan_path)).returncode == 0
        d.wait(lambda s: s["mission"]["state"] == "ready", 30, "upload")
        assert d.cli("mission", "start").returncode == 0
        d.wait(lambda s: s["mission"]["state"] == "running" and s["recorder"]["file"]
               and s["mission"]["progress"] > 0.02, 60, "recording under way")

        t_full = time.monotonic()
        fault.fill(d.proc.pid)
        full = d.wait(_disk_full, 30, "the disk-full state")
        figures["detect_s"] = time.monotonic() - t_full
        assert full["recorder"]["state"] == "stopped"
        assert d.proc.poll() is None

        # The mission state keeps following the autopilot while nothing can be written.
        item0 = full["mission"]["current_item"]
        moving = d.wait(lambda s: s["mission"]["current_item"] >= item0 + 2 or
                        s["mission"]["state"] == "complete", 60, "progress while full")
        assert _disk_full(moving), moving["sentence"]
        assert abs(moving["mission"]["current_item"] - (sim.state()["mission_seq"])) <= 2, \
            (moving["mission"], sim.state())
        assert all(t["state"] == "running" for t in moving["tasks"].values()), moving["tasks"]
        watch = d.cli("status", "--watch", "--count", "1")
        assert f"! {DISK_FULL}" in watch.stdout, watch.stdout

        t_free = time.monotonic()
        fault.free(d.proc.pid)
        resumed = d.wait(lambda s: s["recorder"]["state"] == "recording", 30,
                         "recording to resume")
        figures["resume_s"] = time.monotonic() - t_free
        figures["progress_at_resume"] = resumed["mission"]["progress"]
        assert "_part02" in resumed["recorder"]["file"], resumed["recorder"]
        # ... and the mission record is written again at its next save (every 2 s).
        d.wait(lambda s: s["health"]["ok"] and "disk full" not in s["sentence"], 30,
               "the disk-full state to clear")
        done = d.wait(lambda s: s["mission"]["state"] == "complete", 120, "completion")
        assert done["mission"]["progress"] == pytest.approx(1.0)
    finally:
        code = d.stop()
        print(f"\n[{fault.name}] disk-full state shown {figures.get('detect_s', -1):.2f} s "
              f"after the disk filled (target 2 s); recording resumed "
              f"{figures.get('resume_s', -1):.2f} s after space returned, at "
              f"{figures.get('progress_at_resume', -1):.0%} of the mission")
    assert code == 0
    logs = sorted((fault.data / "logs").glob("*.mcap"))
    part2 = [p for p in logs if "_part02" in p.name]
    assert part2 and describe(part2[0]).complete, [p.name for p in logs]
    fixes = list(iter_topic(part2[0], "/gps/fix"))
    kinds = [m["kind"] for _t, m in iter_topic(part2[0], "/mission/events")]
    assert len(fixes) > 20, len(fixes)
    assert "complete" in kinds, kinds


def test_the_mission_record_is_kept_in_memory_and_retried_when_the_disk_refuses(
        tmp_path: Path) -> None:
    from onboard.executor.state import MissionRecord, StateStore

    store = StateStore(tmp_path / "data")
    (tmp_path / "data").write_bytes(b"")  # a file where the directory must go: ENOTDIR
    rec = MissionRecord("ab" * 32, "reach.plan", 10, "r1", current_index=3)
    assert store.save(rec) is False, "a refused write is reported, never raised"
    assert store.pending == rec and store.problem and "mission.json" in store.problem
    assert store.disk_full is False, "not every write error is a full disk"
    (tmp_path / "data").unlink()
    rec.current_index = 4
    assert store.save(rec) is True
    assert store.problem is None and store.pending is None
    loaded = store.load()
    assert loaded is not None and loaded.current_index == 4
