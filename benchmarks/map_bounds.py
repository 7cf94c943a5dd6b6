"""A monster map: a shared river densified to ~1,000,000 vertices, planned end to end.

The river's boundary is densified with collinear points (``shapely.segmentize``),
so the shape is the original one but the GeoJSON is ~40 MB. ``riverine plan``
runs in a child process; its wall time and peak RSS are printed. The target
(issue 16): it plans, or is refused with a clear message, in <= 30 s within
1.5 GB (a Pi has 4 GB and is ~4x slower per core than a laptop).

    python benchmarks/map_bounds.py [--river NAME] [--vertices 1000000] [--pattern lcover]
                                    [--spacing 10] [--json]

``--fuzz N`` (issue 28) instead plans N maps drawn by the fuzz test's map strategy
(tests/test_bad_input_fuzz.py), each ``riverine plan`` in a forked child killed at
``--limit-s`` (10 s), and prints the worst wall time and peak RSS, the exit codes, and
saves any map over 10 s or 1.5 GB or ending in a traceback (``--keep DIR``)::

    python benchmarks/map_bounds.py --fuzz 1000 [--seed 7] [--seconds 120] [--keep /tmp/slow]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RIVERS = ROOT.parent.parent / "shared" / "rivers"
if not DEFAULT_RIVERS.exists():
    DEFAULT_RIVERS = Path("/work/shared/rivers")


def densified_map(river: Path, vertices: int, out: Path) -> int:
    """Write ``river`` with its boundary densified to about ``vertices`` points; returns the count."""
    import shapely
    from shapely.geometry import mapping, shape

    doc = json.loads(river.read_text())
    feat = doc["features"][0] if doc.get("type") == "FeatureCollection" else doc
    geom = shape(feat["geometry"])
    step = geom.boundary.length / vertices
    dense = shapely.segmentize(geom, step)
    feat = {"type": "Feature", "properties": feat.get("properties", {}), "geometry": mapping(dense)}
    out.write_text(json.dumps(feat))
    return int(shapely.get_num_coordinates(dense))


def run(river: Path, vertices: int, pattern: str, spacing: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / f"{river.stem}_dense.geojson"
        n = densified_map(river, vertices, src)
        plan = Path(tmp) / "dense.plan"
        cmd = [sys.executable, "-c", "import sys; from onboard.cli.main import main; sys.exit(main(sys.argv[1:]))",
               "plan", str(src), "--pattern", pattern, "--spacing", str(spacing), "-o", str(plan), "--json"]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        _pid, status, usage = os.wait4(proc.pid, 0)
        elapsed = time.monotonic() - t0
        out = proc.stdout.read() if proc.stdout else ""
        err = proc.stderr.read() if proc.stderr else ""
        code = os.waitstatus_to_exitcode(status)
        result: dict[str, Any] = {
            "river": river.stem, "vertices": n, "geojson_mb": round(src.stat().st_size / 1e6, 1),
            "pattern": pattern, "spacing_m": spacing, "exit_code": code,
            "elapsed_s": round(elapsed, 2), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            # CPU time is what a busy machine does not inflate (wall time is, by the other jobs).
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
        }
        if code == 0:
            summary = json.loads(out)
            result["covered_reachable_pct"] = summary["metrics"].get("covered_reachable_pct")
            result["warnings"] = summary.get("warnings", [])
        else:
            result["message"] = err.strip().splitlines()[-1] if err.strip() else ""
        return result


def fuzz(n: int, seed: int, seconds: float, limit_s: float, keep: Path,
         report: Any = None) -> dict[str, Any]:
    """Plan ``n`` fuzzed maps; the worst time and memory. After ``seconds``, ``report(stats)``
    is called and the process exits (hypothesis cannot stop a run part-way cleanly)."""
    import contextlib
    import io
    import logging
    import resource

    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hseed
    from hypothesis import strategies as st

    sys.path.insert(0, str(ROOT / "tests"))
    import test_bad_input_fuzz as fuzz_tests

    import missions.river.maps as maps_mod
    from missions.errors import MissionsError

    keep.mkdir(parents=True, exist_ok=True)
    stats: dict[str, Any] = {"maps": 0, "worst_s": 0.0, "worst_rss_mb": 0.0, "exit_codes": {}, "kept": []}
    t_end = time.monotonic() + seconds
    work = Path(tempfile.mkdtemp(prefix="fuzzmaps"))

    def plan_in_child(path: Path) -> tuple[float, str, float]:
        pid = os.fork()
        if pid == 0:  # the child: riverine plan, as the CLI runs it (address space capped at 3 GB)
            code = 3
            try:
                resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))
                from onboard.cli.main import main as cli

                logging.disable(logging.CRITICAL)
                with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
                    code = cli(["plan", str(path), "--pattern", "lcover", "--spacing", "20",
                                "-o", str(path.with_suffix(".plan"))])
            except MissionsError as err:
                code = err.exit_code
            except BaseException:
                code = 3
            os._exit(code)
        t0 = time.monotonic()
        while True:
            r, status, ru = os.wait4(pid, os.WNOHANG)
            if r:
                return time.monotonic() - t0, str(os.waitstatus_to_exitcode(status)), ru.ru_maxrss / 1024
            if time.monotonic() - t0 > limit_s:
                os.kill(pid, 9)
                _, _, ru = os.wait4(pid, 0)
                return time.monotonic() - t0, "timeout", ru.ru_maxrss / 1024
            time.sleep(0.01)

    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def one(data: st.DataObject) -> None:
        if time.monotonic() > t_end:
            if report is not None:
                report(stats)
            sys.stdout.flush()
            os._exit(1 if stats["kept"] else 0)
        captured: dict[str, Path] = {}
        real = maps_mod.load_map
        maps_mod.load_map = lambda m, *a, **k: captured.setdefault("p", Path(m))  # type: ignore[assignment]
        try:  # draw a map exactly as the fuzz test does, without loading it there
            fuzz_tests.test_hostile_maps_are_bad_input_or_fine.hypothesis.inner_test(tmp_path=work, data=data)
        finally:
            maps_mod.load_map = real
        elapsed, code, rss = plan_in_child(captured["p"])
        stats["maps"] += 1
        stats["exit_codes"][code] = stats["exit_codes"].get(code, 0) + 1
        stats["worst_s"] = max(stats["worst_s"], round(elapsed, 2))
        stats["worst_rss_mb"] = max(stats["worst_rss_mb"], round(rss, 1))
        if elapsed > 10 or rss > 1500 or code not in ("0", "2"):
            kept = keep / f"seed{seed}_{stats['maps']}_{code}_{elapsed:.0f}s.geojson"
            kept.write_text(captured["p"].read_text())
            stats["kept"].append(str(kept))

    hseed(seed)(one)()
    return stats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--river", default="rhine_ketsch_mannheim_de")
    ap.add_argument("--rivers", type=Path, default=DEFAULT_RIVERS)
    ap.add_argument("--vertices", type=int, default=1_000_000)
    ap.add_argument("--pattern", default="lcover")
    ap.add_argument("--spacing", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--fuzz", type=int, default=0, metavar="N", help="plan N fuzzed maps instead")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--seconds", type=float, default=1e9, help="stop the fuzzing after this long")
    ap.add_argument("--limit-s", type=float, default=10.0)
    ap.add_argument("--keep", type=Path, default=Path(tempfile.gettempdir()) / "riverine_fuzz_maps")
    args = ap.parse_args()
    if args.fuzz:
        def report(f: dict[str, Any]) -> None:
            if args.json:
                print(json.dumps(f, indent=1))
            else:
                print(f"{f['maps']} fuzzed maps (seed {args.seed}), riverine plan each: worst {f['worst_s']} s, "
                      f"peak RSS {f['worst_rss_mb']} MB (target <= 10 s, <= 1500 MB); exit codes "
                      f"{f['exit_codes']}" + (f"; over the limits or a traceback: {', '.join(f['kept'])}"
                                              if f["kept"] else ""))

        f = fuzz(args.fuzz, args.seed, args.seconds, args.limit_s, args.keep, report)
        report(f)
        return 1 if f["kept"] else 0
    r = run(args.rivers / f"{args.river}.geojson", args.vertices, args.pattern, args.spacing)
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"{r['river']}: {r['vertices']} vertices ({r['geojson_mb']} MB GeoJSON), {r['pattern']} "
              f"s={r['spacing_m']:g} m: exit {r['exit_code']} in {r['elapsed_s']} s ({r['cpu_s']} s CPU), "
              f"peak RSS {r['peak_rss_mb']} MB (target <= 30 s, <= 1500 MB)")
        if "message" in r:
            print(f"  {r['message']}")
        elif r.get("covered_reachable_pct") is not None:
            print(f"  covered {r['covered_reachable_pct']} % of the reachable water")
    return 0


if __name__ == "__main__":
    sys.exit(main())
