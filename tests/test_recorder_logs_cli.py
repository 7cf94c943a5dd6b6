"""``riverine logs list|export|recover|pull`` on a real logs directory."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
import sys
from pathlib import Path

import pytest
from recorder_helpers import T0_MONO_NS, FakeClock, depth_reading

from onboard.cli.main import main
from onboard.recorder import PositionFix, Recorder, RecorderSettings


@pytest.fixture()
def logs(tmp_path: Path) -> Path:
    d = tmp_path / "logs"
    clock = FakeClock()
    # Not compacted: a test damages a part (a compaction in progress would race it).
    rec = Recorder(RecorderSettings(logs_dir=d, min_free_bytes=0, split_s=5.0, compact_finished=False),
                   clock=clock)
    rec.start()
    rec.start_run("r7", b'{"fileType": "Plan"}')
    for k in range(80):  # 8 s: two parts
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, clock.time_ns(), 33.8 + k * 1e-5, -80.85 + k * 1e-5, 0.0))
        raw = 999.0 if k == 40 else 2.0 + k / 100  # one out of range: invalid
        rec.record_depth(depth_reading(mono, clock.time_ns(), raw, 0.5, "DPT", sentence=f"k={k}"))
        rec.tick()
    rec.end_run()
    # An unfinished file left by a crash, from another run.
    data = rec.files[0].read_bytes()
    (d / "20261214T020000Z_r8.mcap").write_bytes(data[: len(data) // 2])
    return d


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def fake_ssh(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, body: str) -> None:
    """``$RIVERINE_SSH`` pointing at a shell script with ``body``."""
    fake = tmp_path / "fake-ssh"
    fake.write_text(f"#!/bin/sh\n{body}\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("RIVERINE_SSH", str(fake))


def test_list_json_shows_runs_parts_and_state(logs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "logs", "list", "--json", "--logs-dir", str(logs))
    assert code == 0
    files = json.loads(out)
    assert [(f["run"], f["part"], f["complete"]) for f in files] == [
        ("20261214T010000Z_r7", 1, True), ("20261214T010000Z_r7", 2, True),
        ("20261214T020000Z_r8", 1, False),
    ]
    assert sum(f["messages"].get("/depth", 0) for f in files[:2]) == 80
    code, out, _ = run_cli(capsys, "logs", "list", "--logs-dir", str(logs))
    assert code == 0 and "20261214T010000Z_r7_part02.mcap" in out and "unfinished" in out


def test_export_csv_xyz_geojson(logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = run_cli(capsys, "logs", "export", "r7", "--format", "csv", "--logs-dir", str(logs))
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 80, "csv holds every sounding, both parts"
    assert [r["valid"] for r in rows].count("0") == 1
    assert float(rows[1]["depth_m"]) == pytest.approx(2.01 + 0.5)
    xyz = tmp_path / "r7.xyz"
    code, _, err = run_cli(capsys, "logs", "export", "r7", "--format", "xyz", "-o", str(xyz),
                           "--logs-dir", str(logs))
    assert code == 0 and "79 soundings" in err
    lines = xyz.read_text().splitlines()
    assert len(lines) == 79, "xyz holds the valid soundings"
    lon, lat, depth = map(float, lines[0].split())
    assert -81 < lon < -80 and 33 < lat < 34 and depth == pytest.approx(2.5), "lon lat depth"
    code, out, _ = run_cli(capsys, "logs", "export", "20261214T010000Z_r7", "--format", "geojson",
                           "--logs-dir", str(logs))
    fc = json.loads(out)
    assert fc["type"] == "FeatureCollection" and len(fc["features"]) == 79
    assert fc["features"][0]["geometry"]["coordinates"] == [lon, lat]


def test_bad_runs_and_files_are_bad_input(logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run_cli(capsys, "logs", "export", "nope", "--logs-dir", str(logs))
    assert code == 2 and "run 'nope': not found" in err
    code, out, err = run_cli(capsys, "logs", "export", "r8", "--logs-dir", str(logs))
    assert code == 2 and "unfinished" in err and "logs recover" in err
    assert out == "", "nothing (not even the CSV header) before the error"
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap")
    code, _, err = run_cli(capsys, "logs", "recover", str(junk))
    assert code == 2 and "junk.mcap: not an MCAP file" in err


def test_recover_reports_what_it_kept(logs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = logs / "20261214T020000Z_r8.mcap"
    code, out, _ = run_cli(capsys, "logs", "recover", str(path), "--json")
    assert code == 0
    rep = json.loads(out)
    assert not rep["was_complete"] and rep["messages"]["/depth"] > 10 and rep["bytes_discarded"] > 0
    code, out, _ = run_cli(capsys, "logs", "export", "r8", "--format", "xyz", "--logs-dir", str(logs))
    # Every recovered sounding but the one out of range (k=40).
    assert code == 0 and len(out.splitlines()) == rep["messages"]["/depth"] - 1
    code, out, _ = run_cli(capsys, "logs", "recover", str(path))
    assert code == 0 and "complete, nothing to do" in out


def test_pull_over_ssh_copies_new_and_changed_files(
    logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A stand-in for ssh that runs the command here, the way sshd runs it on the boat.
    fake_ssh(tmp_path, monkeypatch, 'shift\nexec sh -c "$*"')
    monkeypatch.setenv("PATH", f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    dest = tmp_path / "laptop"
    code, out, err = run_cli(capsys, "logs", "pull", f"pi@boat:{logs}", str(dest), "--json")
    assert code == 0, err
    got = {g["file"]: g for g in json.loads(out)}
    assert len(got) == 3 and all(g["action"] == "copied" for g in got.values())
    for name in got:
        assert (dest / name).read_bytes() == (logs / name).read_bytes()
    assert not list(dest.glob("*.part"))
    # Again: complete files are skipped, the unfinished one is fetched again.
    code, out, _ = run_cli(capsys, "logs", "pull", f"pi@boat:{logs}", str(dest), "--json")
    actions = {g["file"]: g["action"] for g in json.loads(out)}
    assert sorted(actions.values()) == ["skipped", "skipped", "updated"]
    code, _, err = run_cli(capsys, "logs", "pull", "no/such/dir", str(dest))
    assert code == 1 and "not a directory" in err


def test_outputs_in_a_missing_directory_are_bad_input_naming_it(
    logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    missing = tmp_path / "no-such-dir"
    for argv in (
        ("logs", "export", "r7", "--format", "xyz", "-o", str(missing / "r7.xyz"), "--logs-dir", str(logs)),
        ("logs", "recover", str(logs / "20261214T020000Z_r8.mcap"), "-o", str(missing / "r8.mcap")),
    ):
        code, _, err = run_cli(capsys, *argv)
        assert code == 2 and f"directory {missing} does not exist" in err, argv
    assert not missing.exists()


def test_a_failed_export_leaves_no_half_file(
    logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "r8.xyz"
    code, _, err = run_cli(capsys, "logs", "export", "r8", "--format", "xyz", "-o", str(out),
                           "--logs-dir", str(logs))
    assert code == 2 and "unfinished" in err
    assert list(tmp_path.glob("r8.xyz*")) == []


def test_pull_failures_are_messages_not_tracebacks(
    logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # An "ssh" whose remote side prints something that is not the JSON list.
    fake_ssh(tmp_path, monkeypatch, 'echo "Welcome to the boat"')
    code, _, err = run_cli(capsys, "logs", "pull", "pi@boat", str(tmp_path / "laptop"))
    assert code == 1 and "did not print a JSON list" in err
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    code, _, err = run_cli(capsys, "logs", "pull", str(logs), str(a_file / "sub"))
    assert code == 1 and f"pull destination {a_file / 'sub'}: cannot create" in err


def _damage_a_chunk(path: Path) -> None:
    """Flip bits inside one chunk's compressed data, the way a bad SD card does."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    ci = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data = bytearray(path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    for k in range(8):
        data[mid + k] ^= 0xA5
    path.write_bytes(bytes(data))


def test_a_damaged_log_is_named_damaged_by_export_and_survey(
    logs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = sorted(logs.glob("*_r7.mcap"))[0]
    _damage_a_chunk(path)
    damaged = path.read_bytes()
    code, out, err = run_cli(capsys, "logs", "export", str(path), "--format", "xyz")
    assert code == 2 and "damaged" in err and f"riverine logs recover {path}" in err, err
    assert out == "", "nothing exported from a damaged file"
    code, _, err = run_cli(capsys, "survey", "map", str(path), "-o", str(tmp_path / "d.tif"))
    assert code == 2 and "damaged" in err and "riverine logs recover" in err, err
    assert "Traceback" not in err and not (tmp_path / "d.tif").exists()
    code, out, err = run_cli(capsys, "logs", "recover", str(path), "--json")
    assert code == 0, err
    rep = json.loads(out)
    assert not rep["was_complete"] and rep["chunks_lost"] == 1 and rep["lost"]
    assert Path(rep["backup"]).read_bytes() == damaged, "the damaged original is kept"
    code, out, err = run_cli(capsys, "logs", "export", str(path), "--format", "xyz")
    assert code == 0 and len(out.splitlines()) > 10, err


def test_recover_refuses_empty_and_magic_only_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name, data in (("empty.mcap", b""), ("magic.mcap", b"\x89MCAP0\r\n")):
        p = tmp_path / name
        p.write_bytes(data)
        code, out, err = run_cli(capsys, "logs", "recover", str(p))
        assert code == 2 and name in err and "nothing to recover" in err, err
        assert p.read_bytes() == data and not list(tmp_path.glob("*.orig*"))


def test_export_and_recover_outputs_the_os_refuses_name_the_path(
    logs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = sorted(logs.glob("*_r7.mcap"))[0]
    before = path.read_bytes()
    code, out, err = run_cli(capsys, "logs", "export", str(path), "-o", "/proc/riverine-x.csv")
    assert code in (1, 2) and "/proc/riverine-x.csv" in err and "Traceback" not in err, err
    code, out, err = run_cli(capsys, "logs", "export", str(path), "-o", str(logs))
    assert code == 2 and "is a directory" in err, err
    for target in ("/proc/riverine-x.mcap", str(logs)):
        code, out, err = run_cli(capsys, "logs", "recover", str(path), "--force", "-o", target)
        assert code in (1, 2) and target in err and "Traceback" not in err, err
    assert path.read_bytes() == before and not list(logs.glob("*.orig*")), "the original untouched"
