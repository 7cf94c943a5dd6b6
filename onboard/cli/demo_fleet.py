"""``riverine demo --boats N``: N simulated boats on one reach at once (issue 24).

The reach is planned with ``riverine plan --boats N`` (one plan per boat, a crossline at
each seam); each boat gets its own simulator and its own real daemon — its own MAVLink
port, serial ptys, config, control socket and data directory under ``OUT/boatK/`` — and
all are started together, loaded and started over their control sockets, and followed
until every mission is complete. Then each boat's log is summarised as the one-boat demo
does (``OUT/boatK/demo.png``), both tracks are drawn on one picture (``OUT/demo.png``) and
the boats' logs are made into one corrected product (their plans merged, the seams'
crosslines in the crossline check).
"""

from __future__ import annotations

import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from onboard.cli.demo import (
    DEMO_TIMEOUT_S,
    SimBoat,
    _say,
    finish_compaction,
    follow,
    hydro_settings,
    make_product,
    plan_demo,
    prepare_out,
)
from onboard.cli.demo_report import DemoError, format_product, summarise

COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e")


def run_fleet_demo(map_path: Path, out: Path, boats: int, *, spacing_m: float = 25.0, speedup: float = 40.0,
                   timeout_s: float = DEMO_TIMEOUT_S, quiet: bool = False) -> dict[str, Any]:
    t_start = time.monotonic()
    map_path = Path(map_path)
    out, river, attribution = prepare_out(map_path, out, None)
    _say(quiet, f"planning an L-Cover survey of {river.get('title', map_path.name)} for {boats} boats ...")
    plan_demo(map_path, out / "demo.plan", spacing_m, 0.0, ("--boats", str(boats)))
    rigs = []
    for k in range(1, boats + 1):
        work = out / f"boat{k}"
        for sub in ("data", "gauges", "sim"):
            shutil.rmtree(work / sub, ignore_errors=True)
        work.mkdir(exist_ok=True)
        rigs.append(SimBoat(work, out / f"demo.boat{k}.plan", f"boat {k}: "))
    settings = hydro_settings(max(r.stage_rise_s for r in rigs))
    _say(quiet, f"starting {boats} simulators at {speedup:g}x and {boats} daemons ...")
    try:
        # Together: each simulator's stage starts rising at its own start; the gauges are one's.
        with ThreadPoolExecutor(boats) as pool:
            list(pool.map(lambda r: r.start(map_path, speedup, settings, r.work / "gauges", None, True), rigs))
            list(pool.map(lambda r: r.load_and_start(), rigs))
        _say(quiet, f"flying {boats} missions ...")
        follow(rigs, t_start + timeout_s, timeout_s, quiet)
        for r in rigs:
            r.stop_daemon()
    finally:
        for r in rigs:
            r.close()
    summaries = []
    for r in rigs:
        finish_compaction(r.work / "data" / "logs")
        summaries.append(summarise(r.work, map_path, r.plan_path, r.plan, r.metrics, attribution, r.simulated_s,
                                   time.monotonic() - t_start, spacing_m, r.daemon_log, r.daemon_exit, r.cfg_path))
    picture = out / "demo.png"
    draw_fleet(picture, map_path, rigs, summaries, attribution)
    _say(quiet, "making one corrected product of every boat's log ...")
    runs = [Path(f) for s in summaries for f in s.mcap]
    product = make_product(out, runs, rigs[0].work / "gauges", map_path, settings)
    return {"boats": [s.to_dict() for s in summaries], "picture": str(picture),
            "simulated_duration_s": round(max(r.simulated_s for r in rigs), 1),
            "product": product, "wall_s": round(time.monotonic() - t_start, 1)}


def format_fleet(res: dict[str, Any]) -> str:
    lines = [f"riverine demo: {len(res['boats'])} boats, done in {res['simulated_duration_s']:.0f} s simulated "
             f"({res['wall_s']:.0f} s wall)"]
    for k, b in enumerate(res["boats"], 1):
        lines.append(f"  boat {k}: {b['plan']}: {b['distance_m'] / 1000:.2f} km in {b['simulated_duration_s']:.0f} s "
                     f"simulated, {b['valid_soundings']} soundings, {b['coverage_pct']:.1f} % of the water swept, "
                     f"log {', '.join(b['mcap'])}")
    lines.append(f"  picture: {res['picture']}")
    if res.get("product"):
        lines += format_product(res["product"])
    return "\n".join(lines)


def draw_fleet(path: Path, map_path: Path, rigs: list[SimBoat], summaries: list[Any], attribution: str) -> None:
    """Every boat's plan (dashed) and recorded track on the reach."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from shapely.geometry import shape

    from missions.river.geo import LocalProjection
    from onboard.recorder.catalog import iter_topic

    water = shape(json.loads(map_path.read_text())["features"][0]["geometry"])
    proj = LocalProjection(water.centroid.x, water.centroid.y)
    w = proj.geometry_to_local(water)
    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    for poly in getattr(w, "geoms", [w]):
        ax.fill(*poly.exterior.xy, color="#cfe8f7", zorder=0)
        ax.plot(*poly.exterior.xy, color="#4a90c2", lw=0.8, zorder=1)
        for hole in poly.interiors:
            ax.fill(*hole.xy, color="white", zorder=1)
    for k, (r, s) in enumerate(zip(rigs, summaries, strict=True)):
        c = COLOURS[k % len(COLOURS)]
        pxy = [proj.to_local(float(it["params"][5]), float(it["params"][4])) for it in r.plan["mission"]["items"]]
        ax.plot([p[0] for p in pxy], [p[1] for p in pxy], "--", color=c, lw=0.7, alpha=0.6, zorder=2)
        txy = [proj.to_local(float(m["longitude"]), float(m["latitude"]))
               for f in s.mcap for _t, m in iter_topic(Path(f), "/gps/fix")]
        if not txy:
            raise DemoError(f"{s.mcap}: no GPS fixes recorded")
        ax.plot([p[0] for p in txy], [p[1] for p in txy], color=c, lw=1.0, zorder=3,
                label=f"boat {k + 1}: track, {s.distance_m / 1000:.2f} km in {s.simulated_duration_s:.0f} s")
        ax.plot(*txy[0], "o", color=c, zorder=4)
    ax.set_aspect("equal")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"riverine demo: {len(rigs)} boats, recorded tracks over their plans (dashed)")
    fig.text(0.01, 0.01, f"Map: {attribution}", fontsize=7, color="#555555")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
