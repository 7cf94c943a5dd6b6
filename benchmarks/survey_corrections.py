"""Benchmark issue 21's processing: corrections and TPU for 10^6 soundings, and the report.

1. ``apply_corrections`` + ``sounding_tpu`` on N synthetic soundings (arrays only:
   lever arm with attitude, sound speed, draft/settlement, water level; then every
   TPU component) — target: 10^6 in <= 10 s.
2. ``riverine survey report`` end to end on tests/survey_truth.py's run (the issue's
   scenario on the simulator's bed, ~20k soundings, 2 gauges): read, correct, QC,
   grid, S-44, PNG, HTML — target <= 10 s.

Wall and CPU time both printed (the machine is shared: CPU is the steadier figure).

    python benchmarks/survey_corrections.py [--n 1000000] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))


def corrections(n: int) -> dict[str, float]:
    import numpy as np

    from missions.survey import corrections as cor
    from missions.survey.tpu import sounding_tpu

    rng = np.random.default_rng(0)
    t = np.arange(n, dtype=np.int64) * 100_000_000
    inp = cor.CorrectionInputs(
        t_ns=t, x_antenna=rng.uniform(0, 1000, n), y_antenna=rng.uniform(0, 1000, n),
        raw_range_m=rng.uniform(1, 10, n), speed_mps=rng.uniform(0, 2.5, n),
        roll_deg=rng.normal(0, 2, n), pitch_deg=rng.normal(0, 1, n), heading_deg=rng.uniform(0, 360, n),
        convergence_deg=np.full(n, 0.5), sound_speed_mps=np.full(n, 1439.0),
        setup=cor.SurveySetup((1.0, 0.4, 0.3), 0.1, 0.2, 1500.0), vertical="water_level",
        water_level_m=rng.uniform(99.9, 100.3, n), settlement_table=((0.0, 0.0), (2.0, 0.04)),
    )
    # The attitude interpolation is part of the per-sounding work.
    ta = np.arange(0, n * 100_000_000, 50_000_000, dtype=np.int64)
    c0, w0 = time.process_time(), time.perf_counter()
    r, p, h, _ = cor.attitude_at(ta, np.zeros(len(ta)), np.zeros(len(ta)), np.mod(np.arange(len(ta)), 360.0), t)
    c = cor.apply_corrections(inp)
    tp = sounding_tpu(c, distance_to_gauge_m=rng.uniform(0, 2000, n), h_acc_m=np.full(n, 0.02))
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    assert np.isfinite(tp.tvu95_m).all() and np.isfinite(c.bed_elevation_m).all()
    return {"soundings": n, "cpu_s": round(cpu, 2), "wall_s": round(wall, 2)}


def report() -> dict[str, float]:
    import survey_truth as st

    from onboard.cli.main import main

    with tempfile.TemporaryDirectory() as d:
        _, mc, gauges = st.make_run(Path(d))
        args = ["survey", "report", str(mc), "-o", str(Path(d) / "report.html")]
        for g in gauges:
            args += ["--gauge", str(g)]
        c0, w0 = time.process_time(), time.perf_counter()
        assert main(args) == 0
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        size = (Path(d) / "report.html").stat().st_size
    return {"report_cpu_s": round(cpu, 2), "report_wall_s": round(wall, 2), "report_kB": size // 1024}


def run() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = {**corrections(a.n), **report()}
    print(json.dumps(out, indent=1) if a.json else
          f"corrections + TPU for {out['soundings']} soundings: {out['cpu_s']} s CPU, {out['wall_s']} s wall\n"
          f"report (synthetic truth run): {out['report_cpu_s']} s CPU, {out['report_wall_s']} s wall, "
          f"{out['report_kB']} kB")


if __name__ == "__main__":
    run()
