"""`riverine demo` wall time, on an idle machine or beside CPU-bound processes.

Runs the README's main command ``--runs`` times (default 3) with ``--burners``
busy-looping processes beside it (the issue's acceptance: 3/3 with two), prints
each run's exit code, wall time and the load average, and kills the burners.
Targets: every run exits 0; under two minutes each on an idle machine.

    .venv/bin/python benchmarks/demo.py --burners 2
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

from onboard.cli.demo import RIVERINE


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--burners", type=int, default=0, help="CPU-bound processes beside the demo")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
               for _ in range(args.burners)]
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix="riverine-demo-bench-") as tmp:
            for i in range(args.runs):
                t0 = time.monotonic()
                out = subprocess.run([*RIVERINE, "demo", "--json", "--out", str(Path(tmp) / str(i))],
                                     capture_output=True, text=True, check=False)
                wall = time.monotonic() - t0
                results.append({"run": i + 1, "exit": out.returncode, "wall_s": round(wall, 1),
                                "load_avg_1min": os.getloadavg()[0],
                                "error": out.stderr.strip()[-300:] if out.returncode else ""})
    finally:
        for b in burners:
            b.kill()
            b.wait()
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        for r in results:
            print(f"run {r['run']}: exit {r['exit']}, {r['wall_s']:6.1f} s wall, "
                  f"load {r['load_avg_1min']:.1f} {r['error']}")
        ok = sum(1 for r in results if r["exit"] == 0)
        print(f"{ok}/{len(results)} passed with {args.burners} CPU-bound process(es) beside")
    return 0 if all(r["exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
