"""`riverine survey report`: one self-contained HTML file, opened in a real headless Chromium.

Chromium is Debian's package (`apt-get install -y chromium`), driven by playwright's
Python package with ``executable_path`` (no browser download).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
import survey_truth as st

from onboard.cli.main import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("report")
    _, mc, gauges = st.make_run(d)
    out = d / "report.html"
    args = ["survey", "report", str(mc), "-o", str(out), "--datum-name", "test datum"]
    for g in gauges:
        args += ["--gauge", str(g)]
    assert main(args) == 0
    return out


@pytest.mark.slow
def test_report_is_self_contained_and_states_everything(report: Path) -> None:
    text = report.read_text()
    assert not re.search(r"""(src|href)=["'](?!data:)""", text)  # nothing outside the file
    assert "data:image/png;base64," in text
    for needle in ("IHO S-44 (6th edition, 2020) Table 1", "cannot claim feature detection",
                   "Crosslines", "lever arm: antenna to transducer [1.0, 0.4, 0.3]", "Marczak (1997)",
                   "gauge_upstream.csv", "run.mcap", "antenna_to_transducer_m", "test datum",
                   "Rejected soundings", "TPU parameter"):
        assert needle in text, needle


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install -y chromium)")
def test_report_renders_in_headless_chromium(report: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    errors: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(report.as_uri())
            shot = report.with_suffix(".png")
            page.screenshot(path=str(shot), full_page=True)
            widths = page.evaluate("Array.from(document.images).map(i => i.naturalWidth)")
            title = page.title()
        finally:
            browser.close()
    assert errors == []
    assert title == "Riverine survey report"
    assert widths and all(w > 500 for w in widths)  # the maps decoded
    assert shot.stat().st_size > 20_000
