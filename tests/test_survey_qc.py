"""`riverine survey qc`: spikes rejected with their reason (never dropped silently) and
main lines against crosslines at their crossings."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import survey_truth as st

from missions.survey import qc
from onboard.cli.main import main


def test_hampel_filter_rejects_spikes_and_names_them() -> None:
    rng = np.random.default_rng(0)
    z = 5.0 + 0.05 * rng.standard_normal(2000) + np.linspace(0, 1, 2000)  # a sloping bed
    z[[100, 700, 1500]] += [0.8, -1.2, 0.5]  # fish, a dropout, a weed bed
    piece = np.zeros(2000, np.int64)
    rej, med, sig = qc.spikes(z, piece)
    assert {100, 700, 1500} <= set(np.flatnonzero(rej))
    assert rej.sum() <= 6  # a slope and noise are not spikes
    rs = qc.rejections(np.arange(2000, dtype=np.int64), z, rej, med, sig)
    r700 = next(r for r in rs if r.index == 700)
    assert re.search(r"spike: 1\.[12]\d m", r700.reason) and "below the moving median" in r700.reason


def test_crossings_of_two_passes() -> None:
    # A line along x and one along y crossing at the origin, 60 s apart, 0.1 m different.
    s = np.linspace(-20, 20, 201)
    x = np.r_[s, np.zeros_like(s)]
    y = np.r_[np.zeros_like(s), s]
    t = np.r_[np.arange(201), 100 + np.arange(201)].astype(np.int64) * 10**9 // 5
    z = np.r_[np.full(201, -3.0), np.full(201, -2.9)]
    cs = qc.crossings(x, y, z, -z, t, np.r_[np.zeros(201), np.ones(201)].astype(np.int64))
    assert len(cs) == 1
    assert cs[0].difference_m == pytest.approx(0.1)
    assert cs[0].within  # Special at 3 m allows 0.25 m
    stats = qc.crossing_stats(cs)
    assert stats["crossings"] == 1 and stats["within_pct"] == 100.0


@pytest.mark.slow
def test_qc_command_on_crosslines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, mc, gauges = st.make_run(tmp_path)
    rej_csv = tmp_path / "rejected.csv"
    args = ["survey", "qc", str(mc), "--rejected-csv", str(rej_csv), "--json"]
    for g in gauges:
        args += ["--gauge", str(g)]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    c = out["crossings"]
    assert c["crossings"] >= 10  # 3 crosslines over the main lines
    assert c["within_pct"] >= 95.0
    assert abs(c["mean_m"]) < 0.05
    lines = rej_csv.read_text().splitlines()
    assert lines[0] == "index,time_utc,value_m,median_m,reason"
    assert len(lines) - 1 == len(out["rejected"])
    assert all(r["reason"] for r in out["rejected"])


def test_qc_needs_a_vertical_reference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["survey", "qc", str(tmp_path / "none.mcap")]) == 2
    assert "give a vertical reference" in capsys.readouterr().err


def test_gauge_without_zone_stops_qc_naming_file_and_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, mc, gauges = st.make_run(tmp_path, gauge_zone=False)
    assert main(["survey", "qc", str(mc), "--gauge", str(gauges[0])]) == 2
    err = capsys.readouterr().err
    assert "gauge_upstream.csv:3: time" in err and "has no zone" in err


def test_plan_crosslines_cross_the_main_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import shapely.geometry
    import survey_flight as sf

    from missions.plans.planfile import read_plan

    reach = sf.meander_reach()
    doc = {"type": "Feature", "properties": {"name": "meander"},
           "geometry": shapely.geometry.mapping(reach.water_wgs84)}
    m = tmp_path / "reach.geojson"
    m.write_text(json.dumps(doc))
    out = tmp_path / "x.plan"
    assert main(["plan", str(m), "--pattern", "lcover", "--spacing", "10", "-o", str(out),
                 "--crosslines", "8", "--json"]) == 0
    capsys.readouterr()
    plan = read_plan(out)
    ids = plan.parameters["crosslines"]["lines"]
    assert plan.parameters["crosslines"]["pct"] == 8.0 and len(ids) >= 2
    lines = {ln.id: ln for ln in plan.lines}
    main_m = sum(ln.length_m for i, ln in lines.items() if i not in ids)
    cross_m = sum(lines[i].length_m for i in ids)
    assert 0.04 * main_m <= cross_m <= 0.16 * main_m
    x, y = reach.proj.to_local(np.asarray([it.lon for it in plan.items]), np.asarray([it.lat for it in plan.items]))
    for i in ids:
        k = [j for j, it in enumerate(plan.items) if it.line == i]
        a, b = k[0] - 1, k[-1]
        # Across the river: the reach runs along x, so a crossline runs mostly along y.
        assert abs(y[b] - y[a]) > abs(x[b] - x[a])
    assert main(["plan", str(m), "--pattern", "lcover", "--spacing", "10", "-o", str(out),
                 "--crosslines", "80"]) == 2
    assert "--crosslines" in capsys.readouterr().err
