"""The strict time bound of any L-Cover plan (timebound.lcover_time_lower_s) in the plan file's
metrics and in ``riverine metrics`` (text and ``--json``), beside the pattern's ``time_bound_s``.

A crop of the shared Rhine at s = 20 (fast): planned under a 1 m/s profile current, the plan
carries the bound and its ratio; ``riverine metrics`` reprints the bound from the file and divides
its own recomputed time by it; plans without a current, or of another pattern, carry none.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rivercrops import write_crop

from onboard.cli.main import main

pytestmark = pytest.mark.timeout(180)

CURRENT = ["--current", "profile:1.0", "--boat-speed", "2.5"]


@pytest.fixture(scope="module")
def reach(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_crop("rhine_ketsch_mannheim_de", tmp_path_factory.mktemp("tlower") / "rhine_crop.geojson")


def _plan(reach: Path, out: Path, capsys: pytest.CaptureFixture[str], pattern: str = "lcover",
          extra: list[str] | None = None) -> dict[str, float]:
    assert main(["plan", str(reach), "--pattern", pattern, "--spacing", "20", "-o", str(out), "--json",
                 *(extra or [])]) == 0
    m: dict[str, float] = json.loads(capsys.readouterr().out)["metrics"]
    return m


def test_lcover_plan_under_a_current_carries_the_strict_bound(reach: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "l.plan"
    m = _plan(reach, out, capsys, extra=CURRENT)
    low, pred = m["time_lower_bound_s"], m["predicted_time_s"]
    # The strict bound lets the lanes lie anywhere coverage allows and turn for nothing: below the
    # plan's time, but not below what the fastest ground speed over the pattern's own length gives.
    assert 0 < low < pred
    assert m["time_to_lower_bound"] == pytest.approx(pred / low, rel=1e-3)
    assert m["time_to_lower_bound"] > 1.0
    doc = json.loads(out.read_text())["riverine"]["metrics"]
    assert doc["time_lower_bound_s"] == pytest.approx(low, rel=1e-6)
    assert doc["time_bound_s"] == pytest.approx(m["time_bound_s"], rel=1e-6)

    assert main(["metrics", str(out), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)["metrics"]
    assert again["time_lower_bound_s"] == pytest.approx(low, rel=1e-6)  # the plan's own: it needs the frame
    assert again["time_to_lower_bound"] == pytest.approx(again["predicted_time_s"] / low, rel=1e-3)
    assert main(["metrics", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"{again['time_to_lower_bound']:.3f} × the least time any L-Cover plan could take here" in text
    assert f"({low / 3600:.2f} h" in text


def test_no_strict_bound_without_a_current_or_for_other_patterns(reach: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    still = _plan(reach, tmp_path / "still.plan", capsys)
    assert still["time_lower_bound_s"] == 0 and still["time_to_lower_bound"] == 0
    assert main(["metrics", str(tmp_path / "still.plan")]) == 0
    assert "least time any L-Cover plan" not in capsys.readouterr().out
    t = _plan(reach, tmp_path / "t.plan", capsys, pattern="tcover", extra=CURRENT)
    assert t["predicted_time_s"] > 0 and t["time_lower_bound_s"] == 0
