"""``riverine demo --boats 2``: two simulated boats with two real daemons on the demo
reach at once (issue 24): both missions complete, each boat's log is its own, one picture
of both tracks, one corrected product of both logs whose crossline check has the seams'
crossings; bad options exit 2 before anything starts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

RIVERINE = [sys.executable, "-m", "onboard.cli"]


@pytest.mark.timeout(900)
def test_demo_flies_two_boats_and_makes_one_product(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = subprocess.run([*RIVERINE, "demo", "--boats", "2", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=880, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    boats = res["boats"]
    assert len(boats) == 2
    for k, b in enumerate(boats, 1):
        assert b["daemon_exit"] == 0
        assert b["plan"].endswith(f"demo.boat{k}.plan")
        assert b["mcap"] and all(f"/boat{k}/data/logs/" in f for f in b["mcap"])
        assert b["valid_soundings"] > 200 and b["simulated_duration_s"] > 0
    # Each boat surveyed its own part: their tracks' sweeps are mostly apart.
    assert 20 < boats[0]["coverage_pct"] < 90 and 20 < boats[1]["coverage_pct"] < 90
    assert res["simulated_duration_s"] == max(b["simulated_duration_s"] for b in boats)
    img = Image.open(res["picture"])
    assert img.size[0] > 800 and len(img.convert("RGB").getcolors(maxcolors=1 << 24) or []) > 50
    p = res["product"]
    assert p["nodes"] > 300 and p["crosslines"]["crossings"] >= 2, p["crosslines"]


@pytest.mark.parametrize("extra, says", [
    (["--boats", "9"], "--boats"),
    (["--boats", "2", "--plan", "x.plan"], "--plan"),
    (["--boats", "2", "--live", "8765"], "--live"),
])
def test_demo_boats_bad_options_exit_2(tmp_path: Path, extra: list[str], says: str) -> None:
    r = subprocess.run([*RIVERINE, "demo", "--out", str(tmp_path / "o"), *extra], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2 and says in r.stderr
    assert not (tmp_path / "o").exists()
