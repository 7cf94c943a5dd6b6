"""Every file-writing command turns OS errors into a message naming the path (issue 16, point 5).

A directory given as ``-o``, a place nobody may write (``/proc``), a missing
directory and a disk that refuses the data: exit code 2 (a path the user can
change) or 1 (the disk), the path in the message, no traceback, and nothing
written — no target, no temp file. The disk refusing is real: the command runs
in a child process whose RLIMIT_FSIZE is a few kB, so the kernel fails the write
(EFBIG), the same path through the code as a full disk (ENOSPC).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rivercrops import write_crop

from onboard.cli.main import main

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def reach(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_crop("rhine_ketsch_mannheim_de", tmp_path_factory.mktemp("map") / "rhine_crop.geojson")


def _plan(reach: Path, *out: str) -> list[str]:
    return ["plan", str(reach), "--pattern", "lcover", "--spacing", "20", *out]


def _no_traceback(err: str) -> None:
    assert "Traceback" not in err and "Errno" not in err, err


def test_output_naming_a_directory_is_bad_input(reach: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "outdir"
    d.mkdir()
    assert main(_plan(reach, "-o", str(d))) == 2
    err = capsys.readouterr().err
    assert f"{d}: is a directory" in err, err
    _no_traceback(err)
    assert list(d.iterdir()) == []
    # A preview naming a directory: the plan beside it is not written either.
    assert main(_plan(reach, "-o", str(tmp_path / "p.plan"), "--preview", str(d))) == 2
    assert f"{d}: is a directory" in capsys.readouterr().err
    assert not (tmp_path / "p.plan").exists()


def test_output_in_proc_is_bad_input_naming_it(reach: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(_plan(reach, "-o", "/proc/riverine-test.plan")) == 2
    err = capsys.readouterr().err
    assert "/proc/riverine-test.plan: cannot write in /proc" in err and "nothing was written" in err, err
    _no_traceback(err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only-mode directory")
def test_unwritable_directory_is_bad_input(reach: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        assert main(_plan(reach, "-o", str(d / "p.plan"))) == 2
        assert f"directory {d} is not writable" in capsys.readouterr().err
        assert list(d.iterdir()) == []
    finally:
        d.chmod(0o755)


def _small_fsize() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a failed write, not a killed process
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))


def _run_limited(*argv: str) -> subprocess.CompletedProcess[str]:
    code = "import sys; from onboard.cli.main import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                          timeout=110, preexec_fn=_small_fsize, check=False)


def test_disk_refusing_the_plan_is_a_failure_naming_it(reach: Path, tmp_path: Path) -> None:
    out = tmp_path / "big.plan"
    r = _run_limited(*_plan(reach, "-o", str(out)))
    assert r.returncode == 1, r.stderr
    assert f"{out}: cannot write: File too large; nothing was written" in r.stderr, r.stderr
    _no_traceback(r.stderr)
    assert list(tmp_path.iterdir()) == [], "no plan, no temp file"


def test_survey_map_output_naming_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import survey_flight as sf

    reach = sf.meander_reach(length_m=200.0)
    plan = sf.lines_plan(reach)
    log = sf.write_mcap(tmp_path / "run.mcap", reach, plan, sf.fly(reach, plan))
    d = tmp_path / "maps"
    d.mkdir()
    assert main(["survey", "map", str(log), "-o", str(d), "--resolution", "3"]) == 2
    err = capsys.readouterr().err
    assert f"{d}: is a directory" in err, err
    _no_traceback(err)
    assert list(d.iterdir()) == []


def test_one_atomic_write_fsyncs_the_file_and_then_its_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Plan files (``missions``) and the executor's mission record (``onboard``) share one
    ``atomic_write``: after the rename the directory is fsynced, or a power cut can lose the
    rename and bring the old record back. The fsyncs are observed, not mocked away."""
    import stat

    from drivers.shared import fileio
    from onboard.executor.state import MissionRecord, StateStore

    real_fsync = os.fsync
    synced: list[str] = []

    def watching(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", watching)
    fileio.atomic_write(tmp_path / "a.plan", b"{}")
    assert synced == ["file", "dir"]
    synced.clear()
    assert StateStore(tmp_path / "data").save(MissionRecord("ab" * 32, "a.plan", 3, "r1"))
    assert synced == ["file", "dir"], "the mission record goes through the same atomic_write"
