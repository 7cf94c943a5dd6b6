"""Issue 28, class 1: no command writes over one of its inputs or one output over another.

Each case names the same file differently (as given, relative with ``..``, a symlink, a
hard link) and checks exit 2 naming both, with every file byte for byte as it was.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from onboard.cli.main import main

RIVERS = Path(__file__).parent / "data" / "rivers"
RHINE = RIVERS / "rhine_ketsch_mannheim_de.geojson"


def _digest(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


@pytest.fixture
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    shutil.copy(RHINE, tmp_path / "r.geojson")
    (tmp_path / "sub").mkdir()
    os.symlink("r.geojson", tmp_path / "link.geojson")
    os.link(tmp_path / "r.geojson", tmp_path / "hard.geojson")
    monkeypatch.chdir(tmp_path)
    return tmp_path


PLAN = ["plan", "--pattern", "lcover", "--spacing", "40"]

CASES: dict[str, list[str]] = {
    "-o onto the map": [*PLAN, "r.geojson", "-o", "r.geojson"],
    "-o onto the map through ..": [*PLAN, "r.geojson", "-o", "sub/../r.geojson"],
    "-o onto the map's symlink": [*PLAN, "r.geojson", "-o", "link.geojson"],
    "-o onto the map's hard link": [*PLAN, "r.geojson", "-o", "hard.geojson"],
    "map given as a symlink, -o the target": [*PLAN, "link.geojson", "-o", "./r.geojson"],
    "--export onto the map": [*PLAN, "r.geojson", "-o", "p.plan", "--export", "r.geojson"],
    "--preview onto the map": [*PLAN, "r.geojson", "-o", "p.plan", "--preview", "hard.geojson"],
    "--preview onto -o": [*PLAN, "r.geojson", "-o", "p.plan", "--preview", "p.plan"],
    "--export onto --preview": [*PLAN, "r.geojson", "-o", "p.plan", "--preview", "p.png", "--export", "./p.png"],
    "--export's markers onto the map": [*PLAN, "r.geojson", "-o", "p.plan", "--export", "r.markers.geojson",
                                        "--export", "r.geojson"],
}


@pytest.mark.parametrize("name", list(CASES))
def test_plan_refuses_to_write_over_its_input_or_another_output(
        work: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    before = _digest(work)
    assert main(CASES[name]) == 2, name
    err = capsys.readouterr().err
    assert "is the same file as" in err and "nothing was written" in err, err
    assert _digest(work) == before, "a file was written or changed"


def test_a_distinct_output_beside_the_map_is_written(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = hashlib.sha256((work / "r.geojson").read_bytes()).hexdigest()
    assert main([*PLAN, "r.geojson", "-o", "sub/../p.plan", "--export", "p.geojson"]) == 0
    capsys.readouterr()
    assert (work / "p.plan").exists() and (work / "p.markers.geojson").exists()
    assert hashlib.sha256((work / "r.geojson").read_bytes()).hexdigest() == before


def _survey_cases(d: Path) -> dict[str, list[str]]:
    return {
        "map -o onto the log": ["survey", "map", "run.mcap", "-o", "run.mcap"],
        "map --png onto the log's hard link": ["survey", "map", "run.mcap", "-o", "d.tif", "--png", "hard.mcap"],
        "map --csv onto --xyz": ["survey", "map", "run.mcap", "-o", "d.tif", "--csv", "x.txt", "--xyz", "x.txt"],
        "map's .prj sidecar onto the plan": ["survey", "map", "run.mcap", "--plan", "reach.prj", "-o", "d.tif",
                                             "--csv", "reach.csv"],
        "coverage --png onto the plan": ["survey", "coverage", "run.mcap", "--plan", "reach.plan", "--png",
                                         "link.plan"],
        "fill -o onto the plan": ["survey", "fill", "run.mcap", "--plan", "reach.plan", "-o", "sub/../reach.plan"],
        "fill --png onto -o": ["survey", "fill", "run.mcap", "--plan", "reach.plan", "-o", "g.plan", "--png",
                               "g.plan"],
        "logs export -o onto the run": ["logs", "export", "--logs-dir", str(d), "run.mcap", "-o", "hard.mcap"],
        "logs recover -o onto the file": ["logs", "recover", "run.mcap", "-o", "./run.mcap"],
        "logs pull into the source": ["logs", "pull", str(d), "sub/.."],
    }


@pytest.mark.parametrize("name", list(_survey_cases(Path())))
def test_survey_and_logs_refuse_to_write_over_an_input(
        work: Path, name: str, capsys: pytest.CaptureFixture[str]) -> None:
    # Contents do not matter: the check comes before anything is read.
    (work / "run.mcap").write_bytes(b"\x89MCAP0\r\n" + b"x" * 100)
    os.link(work / "run.mcap", work / "hard.mcap")
    (work / "reach.plan").write_text("{}")
    (work / "reach.prj").write_text("PROJCS")
    os.symlink("reach.plan", work / "link.plan")
    before = _digest(work)
    assert main(_survey_cases(work)[name]) == 2, name
    err = capsys.readouterr().err
    assert "is the same file as" in err, err
    assert "Traceback" not in err
    assert _digest(work) == before


def test_check_distinct_names_both(tmp_path: Path) -> None:
    from drivers.shared.fileio import OutputPathError, check_distinct

    a = tmp_path / "a.txt"
    a.write_text("x")
    with pytest.raises(OutputPathError) as e:
        check_distinct([("MAP", a)], [("-o", tmp_path / "." / "a.txt")])
    assert "-o" in str(e.value) and "MAP" in str(e.value) and "a.txt" in str(e.value)
    check_distinct([("MAP", a)], [("-o", tmp_path / "b.txt"), ("--png", tmp_path / "c.txt")])
    # Two inputs may be one file (reading twice harms nothing): only writes are refused.
    check_distinct([("A", a), ("B", a)], [])
    loop = tmp_path / "loop"
    os.symlink(loop, loop)
    with pytest.raises(OutputPathError):
        check_distinct([], [("-o", loop), ("--png", loop)])



def test_demo_refuses_a_plan_it_would_delete_first(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "riverine-demo"
    (out / "data").mkdir(parents=True)
    last = out / "demo.plan"
    last.write_text('{"fileType": "Plan"}')
    kept = out / "data" / "kept.plan"
    kept.write_text("{}")
    before = _digest(out)
    assert main(["demo", "--out", str(out), "--plan", str(last)]) == 2
    err = capsys.readouterr().err
    assert "--out (its demo.plan)" in err and "is the same file as --plan" in err, err
    assert main(["demo", "--out", str(out), "--plan", str(kept)]) == 2
    assert "which the demo clears" in capsys.readouterr().err
    assert _digest(out) == before and kept.exists()
