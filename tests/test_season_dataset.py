"""Issue 25: a season's runs as a Parquet dataset (``survey ingest``): once each, crash-safe,
bad input refused with nothing written; and the daemon never loads dask or pyarrow."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import season_fixture
import survey_flight as sf

from missions.river.geo import LocalProjection
from missions.season.dataset import load_catalogue, read_box, select
from onboard.cli.main import main

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return season_fixture.season_runs(tmp_path_factory.mktemp("season"), 3)


def _ingest(logs: list[Path], into: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, str, str]:
    rc = main(["survey", "ingest", *map(str, logs), "--into", str(into), "--reach", "meander", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _content(root: Path) -> dict[str, object]:
    """What a reader gets: every catalogued run with its rows, and all soundings in order."""
    sel = select(root)
    d = read_box(sel, None, columns=("x_m", "y_m", "depth_m", "t_ns"))
    cat = load_catalogue(root)
    return {"runs": sorted((r["run_id"], r["soundings"]) for r in cat["runs"]),
            "rows": {c: np.asarray(d[c]).tolist() for c in ("x_m", "y_m", "depth_m", "t_ns")}}


def test_a_run_ingested_twice_is_stored_once(runs: list[Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    ds = tmp_path / "ds"
    rc, out, _ = _ingest(runs[:2], ds, capsys, "--boat", "Kingfisher")
    assert rc == 0, out
    first = _content(ds)
    # the same logs again, one under another name, and a new one
    copy = tmp_path / "renamed.mcap"
    copy.write_bytes(runs[0].read_bytes())
    rc, out, _ = _ingest([copy, runs[1], runs[2]], ds, capsys, "--json")
    assert rc == 0
    res = json.loads(out)
    assert [r["log"] for r in res["already_stored"]] == [str(copy), str(runs[1])]
    assert [r["log"] for r in res["written"]] == [runs[2].name]
    cat = load_catalogue(ds)
    assert len(cat["runs"]) == 3 and len({r["run_id"] for r in cat["runs"]}) == 3
    n = {r["run_id"]: r["soundings"] for r in cat["runs"]}
    files = [p for p in (ds / "soundings").rglob("*.parquet")]
    assert sum(pq.read_metadata(p).num_rows for p in files) == sum(n.values())
    # the catalogue says which boat, when and where
    r0 = cat["runs"][0]
    assert r0["boat"] == "Kingfisher" and r0["reach"] == "meander" and r0["t_start_utc"].startswith("2026-12-11")
    assert cat["crs"] == "EPSG:32617" and r0["extent_m"][0] < r0["extent_m"][2]
    # a date range reads only its partitions
    later = select(ds, since="2026-12-12")
    assert all("date=2026-12-11" not in p[0] for p in later.parts) and later.rows == n[cat["runs"][1]["run_id"]] * 2
    assert _content(ds)["rows"] != first["rows"]


def test_a_kill_mid_ingest_leaves_a_readable_dataset_and_the_next_ingest_completes_it(
        runs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    clean = tmp_path / "clean"
    assert _ingest(runs, clean, capsys)[0] == 0
    ds = tmp_path / "killed"
    seed = int(os.environ.get("RIVERINE_TEST_SEED", time.time_ns() % 10_000))
    rng = random.Random(seed)
    exe = Path(sys.executable).parent / "riverine"

    def cmd(into: Path) -> list[str]:
        return [str(exe), "survey", "ingest", *map(str, runs), "--into", str(into), "--reach", "meander"]

    # Measure how long a whole ingest takes here, then kill one at a random moment of it.
    t0 = time.monotonic()
    subprocess.run(cmd(tmp_path / "timing"), check=True, capture_output=True, timeout=90)
    span = time.monotonic() - t0
    delay = rng.uniform(0.2, span)
    proc = subprocess.Popen(cmd(ds), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    note = f"seed {seed}, killed after {delay:.2f} s of {span:.2f} s"
    if (ds / "catalogue.json").exists():
        cat = load_catalogue(ds)  # whole JSON, never half
        for r in cat["runs"]:  # every run it lists is there in full
            assert sum(pq.read_metadata(ds / p["path"]).num_rows for p in r["partitions"]) == r["soundings"], note
        if cat["runs"]:
            select(ds)  # and readable
    assert _ingest(runs, ds, capsys)[0] == 0, note
    assert _content(ds) == _content(clean), note
    assert not list(ds.rglob(".*.tmp")), note


def _other_zone_run(directory: Path) -> Path:
    """The fixture's reach moved one UTM zone east (EPSG:32618)."""
    base = sf.meander_reach(length_m=200.0)
    reach = sf.Reach(LocalProjection(-74.95, 33.80), base.water_local, base.centreline_local, base.truth)
    plan = sf.lines_plan(reach)
    return sf.write_mcap(directory / "elsewhere.mcap", reach, plan, sf.fly(reach, plan))


def test_bad_input_is_refused_by_name_and_nothing_is_written(runs: list[Path], tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    ds = tmp_path / "ds"
    assert _ingest(runs[:1], ds, capsys)[0] == 0
    before = {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()}
    other = _other_zone_run(tmp_path)
    rc, _, err = _ingest([runs[1], other], ds, capsys)
    assert rc == 2 and str(other) in err and "EPSG:32618" in err and "EPSG:32617" in err, err
    after = {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()}
    assert after == before  # not even runs[1], given with it
    # a dataset path that is a file
    f = tmp_path / "notes.txt"
    f.write_text("not a dataset")
    rc, _, err = _ingest(runs[:1], f, capsys)
    assert rc == 2 and f"{f}: is a file" in err and f.read_text() == "not a dataset"
    rc = main(["survey", "map", "--dataset", str(f), "-o", str(tmp_path / "m.tif")])
    assert rc == 2 and f"{f}: is a file" in capsys.readouterr().err
    # a reach the dataset does not have
    rc = main(["survey", "map", "--dataset", str(ds), "--reach", "nowhere", "-o", str(tmp_path / "m.tif")])
    assert rc == 2 and "'nowhere'" in capsys.readouterr().err and not (tmp_path / "m.tif").exists()
    # logs and a dataset at once
    rc = main(["survey", "map", str(runs[0]), "--dataset", str(ds), "-o", str(tmp_path / "m.tif")])
    assert rc == 2 and "not both" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_a_scheduler_that_does_not_answer_is_named(runs: list[Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    ds = tmp_path / "ds"
    assert _ingest(runs[:1], ds, capsys)[0] == 0
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    rc = main(["survey", "map", "--dataset", str(ds), "--scheduler", addr, "--connect-timeout", "3",
               "-o", str(tmp_path / "m.tif")])
    err = capsys.readouterr().err
    assert rc == 2 and addr in err and "no dask scheduler answered" in err, err
    assert not (tmp_path / "m.tif").exists()


@pytest.mark.timeout(60)
def test_the_daemon_and_survey_map_without_a_dataset_load_neither_dask_nor_pyarrow(runs: list[Path],
                                                                                   tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "import onboard.daemon.app\n"
        "from onboard.cli.main import main\n"
        f"assert main(['survey', 'map', {str(runs[0])!r}, '-o', {str(tmp_path / 'm.tif')!r}, '--resolution', '4']) == 0\n"
        "print('LOADED:' + ' '.join(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('dask', 'distributed', 'pyarrow'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=50, check=True)
    loaded = [ln for ln in out.stdout.splitlines() if ln.startswith("LOADED:")]
    assert loaded == ["LOADED:"], out.stdout


def test_coverage_and_the_gap_plan_over_the_dataset_are_the_logs_own(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    logs = season_fixture.season_runs(tmp_path, 2, silent_lines=(2,))
    plan = tmp_path / "plan.plan"
    ds = tmp_path / "ds"
    assert _ingest(logs, ds, capsys)[0] == 0

    def coverage(*src: str) -> dict[str, object]:
        assert main(["survey", "coverage", *src, "--plan", str(plan), "--json"]) == 0
        out: dict[str, object] = json.loads(capsys.readouterr().out)
        return out

    from_logs = coverage(*map(str, logs))
    from_ds = coverage("--dataset", str(ds), "--reach", "meander")
    assert from_ds["sounded_area_m2"] == from_logs["sounded_area_m2"]
    assert from_ds["gap_area_m2"] == from_logs["gap_area_m2"] > 100
    assert len(from_ds["gaps"]) == len(from_logs["gaps"]) >= 1  # type: ignore[arg-type]
    gaps = tmp_path / "gaps.plan"
    assert main(["survey", "fill", "--dataset", str(ds), "--plan", str(plan), "-o", str(gaps), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert gaps.exists() and res["lines"] and res["survey_length_m"] > 100


def test_with_a_datum_the_dataset_stores_the_corrected_soundings_and_their_tpu(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import pyarrow.compute as pc
    import survey_truth as st

    from missions.survey.logs import read_logs
    from missions.survey.process import DatumOptions, process
    from missions.survey.sensors import read_sensors

    _, log, gauges = st.make_run(tmp_path)
    ds = tmp_path / "ds"
    rc, out, err = _ingest([log], ds, capsys, *(a for g in gauges for a in ("--gauge", str(g))), "--datum-name", "D")
    assert rc == 0, err
    run = load_catalogue(ds)["runs"][0]
    assert run["corrected"] and "D" in run["vertical_datum"]
    tables = [pq.read_table(ds / p["path"]) for p in run["partitions"]]
    import pyarrow as pa

    t = pa.concat_tables(tables).sort_by([("seq", "ascending")])
    pr = process(read_logs([log]), read_sensors([log]), None,
                 DatumOptions(vertical="water_level", gauges=tuple(map(str, gauges)), datum_name="D"))
    assert t.num_rows == pr.corrected.n
    np.testing.assert_array_equal(t.column("bed_elevation_m").to_numpy(), pr.corrected.bed_elevation_m)
    np.testing.assert_array_equal(t.column("tvu95_m").to_numpy(), pr.tpu.tvu95_m)
    np.testing.assert_array_equal(t.column("x_m").to_numpy(), pr.corrected.x)
    rejected = pc.bit_wise_and(t.column("flags"), 1).to_numpy().astype(bool)
    np.testing.assert_array_equal(rejected, pr.rejected)
    assert run["rejected"] == int(pr.rejected.sum())
