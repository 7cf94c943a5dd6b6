"""Runs of a season for the season tests: the survey fixture's meander flown on several days.

Each run is ``survey_flight``'s recorder log (real MCAP, docs/contracts.md) of the same
plan flown on another day with its own noise, so the runs overlap on the reach as a
season's runs do.
"""

from __future__ import annotations

import json
from pathlib import Path

import survey_flight as sf

DAY_NS = 86_400 * 10**9


def season_runs(directory: Path, n: int = 3, *, length_m: float = 300.0, rate_hz: float = 5.0,
                silent_lines: tuple[int, ...] = ()) -> list[Path]:
    """``n`` logs of one reach, a day apart, and the plan flown (``directory/plan.plan``)."""
    reach = sf.meander_reach(length_m=length_m)
    plan = sf.lines_plan(reach, spacing_m=10.0)
    (directory / "plan.plan").write_text(json.dumps(plan.doc))
    out = []
    for i in range(n):
        flight = sf.fly(reach, plan, rate_hz=rate_hz, seed=10 + i, t0_ns=sf.T0_NS + i * DAY_NS)
        out.append(sf.write_mcap(directory / f"run{i}.mcap", reach, plan, flight, silent_lines=silent_lines))
    return out
