"""The survey commands' progress bar: drawn on a terminal, silent in a pipe."""

from __future__ import annotations

import io
import os
import pty
import subprocess
import sys
from pathlib import Path

from missions.survey.progress import Progress, bar


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_draws_stages_on_a_terminal_and_clears() -> None:
    out = _Tty()
    with Progress("survey map", out) as p:
        p.stage("reading the logs", 0.0, 0.1)
        p.stage("kriging", 0.1, 0.9)
        p(2048, 4096)
        p(4096, 4096)
    text = out.getvalue()
    assert "survey map: [" in text and "reading the logs" in text and "kriging" in text
    assert " 90 %" in text  # the stage's end: 0.1 + 0.8 * 4096/4096 (drawn at most 10 times a second)
    assert text.endswith("\r")  # the line is cleared at the end
    assert bar(0.5, 10) == "[#####-----]" and bar(2.0, 4) == "[####]" and bar(-1, 2) == "[--]"


def test_bar_is_silent_off_a_terminal() -> None:
    out = io.StringIO()
    p = Progress("survey qc", out)
    p.stage("crossings", 0.0, 1.0)
    p(1, 1)
    p.close()
    assert out.getvalue() == ""


def test_survey_map_draws_its_bar_on_a_terminal_only(tmp_path: Path) -> None:
    # A real pty as stderr: the bar is drawn there, stdout (piped) stays a clean result.
    import survey_flight as sf  # the tests' kinematic flight, MCAP by the contract

    reach = sf.meander_reach(length_m=200.0)
    plan = sf.lines_plan(reach)
    mc = sf.write_mcap(tmp_path / "run.mcap", reach, plan, sf.fly(reach, plan))
    master, slave = pty.openpty()
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "survey", "map", str(mc), "-o",
                           str(tmp_path / "d.tif"), "--json"], stdout=subprocess.PIPE, stderr=slave,
                          timeout=170, check=False)
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    assert proc.returncode == 0, err[-2000:]
    assert b"survey map: [" in err and b"kriging" in err and b"writing" in err, err[-2000:]
    assert proc.stdout.lstrip().startswith(b"{")
