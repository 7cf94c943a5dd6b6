"""What ``riverine demo`` reports: the run's MCAP files read back (distance, duration,
soundings, coverage achieved) and the track drawn over the plan.

Standard library only at module level (``riverine --help`` imports the command that
imports this); shapely, matplotlib and the MCAP reader load inside :func:`summarise`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from onboard.common.errors import OnboardError


class DemoError(OnboardError):
    """The demo could not run (a part failed); the message says which and where."""

    exit_code = 1



@dataclass(frozen=True, slots=True)
class DemoSummary:
    river: str
    attribution: str
    plan: str
    pattern: str
    planned_length_m: float
    planned_coverage_pct: float | None
    distance_m: float
    duration_s: float
    simulated_duration_s: float
    wall_s: float
    soundings: int
    valid_soundings: int
    depth_min_m: float | None
    depth_max_m: float | None
    coverage_pct: float
    fixes: int
    events: int
    mcap: list[str]
    picture: str
    config: str
    daemon_log: str
    daemon_exit: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def format_summary(s: DemoSummary) -> str:
    cov = f"{s.planned_coverage_pct:.1f} %" if s.planned_coverage_pct is not None else "n/a"
    depth = (f"{s.depth_min_m:.1f}-{s.depth_max_m:.1f} m" if s.depth_min_m is not None
             and s.depth_max_m is not None else "n/a")
    lines = [
        f"Survey of {s.river} ({s.pattern}, plan {s.planned_length_m:.0f} m, "
        f"planned coverage {cov})",
        f"  distance   {s.distance_m:8.0f} m",
        f"  duration   {s.simulated_duration_s / 60:8.1f} min at the boat (simulated clock; "
        f"{s.duration_s:.0f} s here, {s.wall_s:.0f} s for the whole demo)",
        f"  soundings  {s.soundings:8d} ({s.valid_soundings} valid, depth {depth})",
        f"  coverage   {s.coverage_pct:8.1f} % of the river (track swept at the pass spacing)",
        f"  fixes      {s.fixes:8d}; mission events {s.events}",
        f"  MCAP       {', '.join(s.mcap)}",
        f"  picture    {s.picture}",
        f"  config     {s.config}; daemon log {s.daemon_log} (exit {s.daemon_exit})",
        f"  map data   {s.attribution}",
    ]
    return "\n".join(lines)


def summarise(out: Path, map_path: Path, plan_path: Path, plan: dict[str, Any],
              metrics: dict[str, Any], attribution: str, simulated_s: float, wall_s: float,
              spacing_m: float, daemon_log: Path, daemon_exit: int,
              cfg_path: Path) -> DemoSummary:
    """Read the run's MCAP back: distance, duration, soundings, coverage; draw the PNG."""
    from shapely.geometry import LineString, shape

    from missions.geo import LocalProjection
    from onboard.recorder.catalog import iter_topic

    files = sorted((out / "data" / "logs").glob("*.mcap"))
    runs = [f for f in files if "_idle" not in f.name]
    if not runs:
        raise DemoError(f"no MCAP file under {out / 'data' / 'logs'}")
    fixes: list[tuple[int, float, float]] = []
    mono: list[int] = []  # receipt times: this computer's clock (log times are the GPS's)
    depths: list[tuple[float, float, float]] = []
    soundings = 0
    events = 0
    for f in runs:
        for t, msg in iter_topic(f, "/gps/fix"):
            fixes.append((t, float(msg["longitude"]), float(msg["latitude"])))
            mono.append(int(msg["t_mono_ns"]))
        for _t, msg in iter_topic(f, "/depth"):
            soundings += 1
            if msg.get("valid") and msg.get("latitude") is not None:
                depths.append((float(msg["longitude"]), float(msg["latitude"]),
                               float(msg["depth_m"])))
        events += sum(1 for _ in iter_topic(f, "/mission/events"))
    if len(fixes) < 2:
        raise DemoError(f"{runs[0].name}: fewer than two GPS fixes recorded")
    water = shape(json.loads(map_path.read_text())["features"][0]["geometry"])
    c = water.centroid
    proj = LocalProjection(c.x, c.y)
    w_local = proj.geometry_to_local(water)
    xy = [proj.to_local(lon, lat) for _t, lon, lat in fixes]
    track = LineString([(float(x), float(y)) for x, y in xy])
    distance = track.length
    swept = track.buffer(spacing_m / 2, cap_style="flat").intersection(w_local)
    coverage = 100.0 * swept.area / w_local.area
    duration_s = (max(mono) - min(mono)) / 1e9
    picture = out / "demo.png"
    _draw(picture, w_local, proj, plan, track, depths, attribution)
    dvals = [d for *_ll, d in depths]
    return DemoSummary(
        river=str(map_path.name), attribution=attribution, plan=str(plan_path),
        pattern=str(plan.get("riverine", {}).get("pattern", "lcover")),
        planned_length_m=round(float(metrics.get("path_length_m") or _plan_length(plan, proj)), 1),
        planned_coverage_pct=metrics.get("covered_area_pct"),
        distance_m=round(distance, 1), duration_s=round(duration_s, 1),
        simulated_duration_s=round(simulated_s, 1), wall_s=round(wall_s, 1),
        soundings=soundings, valid_soundings=len(depths),
        depth_min_m=round(min(dvals), 2) if dvals else None,
        depth_max_m=round(max(dvals), 2) if dvals else None,
        coverage_pct=round(coverage, 1), fixes=len(fixes), events=events,
        mcap=[str(f) for f in runs], picture=str(picture), config=str(cfg_path),
        daemon_log=str(daemon_log), daemon_exit=daemon_exit)


def _plan_length(plan: dict[str, Any], proj: Any) -> float:
    """Length of the plan's path through its waypoints, m (when it carries no metrics)."""
    from shapely.geometry import LineString

    pts = [proj.to_local(float(it["params"][5]), float(it["params"][4]))
           for it in plan["mission"]["items"]]
    return float(LineString(pts).length) if len(pts) > 1 else 0.0


def _draw(path: Path, water: Any, proj: Any, plan: dict[str, Any], track: Any,
          depths: list[tuple[float, float, float]], attribution: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    polys = list(getattr(water, "geoms", [water]))
    for poly in polys:
        x, y = poly.exterior.xy
        ax.fill(x, y, color="#cfe8f7", zorder=0)
        ax.plot(x, y, color="#4a90c2", lw=0.8, zorder=1)
        for hole in poly.interiors:
            hx, hy = hole.xy
            ax.fill(hx, hy, color="white", zorder=1)
    if depths:
        dxy = [proj.to_local(lon, lat) for lon, lat, _d in depths]
        sc = ax.scatter([p[0] for p in dxy], [p[1] for p in dxy], c=[d for *_x, d in depths],
                        s=9, cmap="viridis_r", zorder=2, label="soundings (placed)",
                        linewidths=0)
        fig.colorbar(sc, ax=ax, label="depth below surface, m", shrink=0.8)
    items = plan["mission"]["items"]
    pxy = [proj.to_local(float(it["params"][5]), float(it["params"][4])) for it in items]
    ax.plot([p[0] for p in pxy], [p[1] for p in pxy], "--", color="black", lw=0.9,
            label=f"plan ({len(items)} waypoints)", zorder=3)
    tx, ty = track.xy
    ax.plot(tx, ty, color="#d9480f", lw=0.8, label="track (recorded GPS fixes)", zorder=4)
    ax.plot(tx[0], ty[0], "o", color="green", zorder=5, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.legend(loc="best", fontsize=8)
    pattern = str(plan.get("riverine", {}).get("pattern", ""))
    pretty = {"lcover": "L-Cover", "zcover": "Z-Cover", "zcover-fixed": "fixed-angle Z-Cover",
              "tcover": "T-Cover"}.get(pattern, pattern or "survey")
    ax.set_title(f"riverine demo: recorded track over the {pretty} plan")
    fig.text(0.01, 0.01, f"Map: {attribution}", fontsize=7, color="#555555")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
