"""``riverine plan --boats N``: one plan file per boat, written together (all or nothing),
with the fleet's figures (docs/planner.md, "Several boats")."""

from __future__ import annotations

import io
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import shapely
from shapely.geometry import LineString

from drivers.shared.fileio import write_all
from missions.planner.base import PlanParams
from missions.planner.split import BoatPart, Fleet, FleetPlan, plan_fleet
from missions.plans import metrics as metrics_mod
from missions.plans.assemble import to_plan
from missions.plans.exports import export_files
from missions.plans.planfile import Plan, dumps
from missions.river.geo import LonLat
from missions.river.maps import load_map


def boat_path(path: Path, boat: int) -> Path:
    """``out.plan`` → ``out.boat1.plan``; ``out.plan.json`` → ``out.boat1.plan.json``."""
    name = path.name
    head, dot, tail = name.partition(".") if not name.startswith(".") else (name, "", "")
    return path.with_name(f"{head}.boat{boat}{dot}{tail}")


def boat_outputs(outputs: list[tuple[Path, str]], n: int) -> list[tuple[Path, str, int]]:
    """Every file of a fleet plan: plans and exports per boat (1…n), one preview of all (0)."""
    out: list[tuple[Path, str, int]] = []
    for path, what in outputs:
        if what == "preview":
            out.append((path, what, 0))
        else:
            out.extend((boat_path(path, k), what, k) for k in range(1, n + 1))
    return out


def coverage_figures(fp: FleetPlan, footprint_m: float) -> dict[str, float]:
    """How much of the single-boat plan's covered water the boats' union covers (%), and of the water."""
    water = fp.river.water_local

    def swept(pts: Any) -> Any:
        return LineString(pts).buffer(footprint_m / 2.0, quad_segs=4)

    single = swept(fp.single.pts).intersection(water)
    union = shapely.union_all([swept(p.pts_in(fp.river)) for p in fp.parts]).intersection(water)
    return {"union_of_single_pct": 100.0 * single.intersection(union).area / max(single.area, 1e-9),
            "union_covered_area_pct": 100.0 * union.area / max(water.area, 1e-9),
            "single_covered_area_pct": 100.0 * single.area / max(water.area, 1e-9)}


def intrusion_figures(fp: FleetPlan) -> list[dict[str, float]]:
    """Per boat: how far its path and fence reach into other boats' parts beyond the overlap."""
    out = []
    ov = fp.overlap_m
    for p in fp.parts:
        line = LineString(p.pts_in(fp.river))
        others = shapely.union_all([q.part for q in fp.parts if q is not p])
        allowed = p.part.buffer(ov + 0.5, quad_segs=8)
        beyond = others.difference(allowed) if not others.is_empty else others
        out.append({"boat": p.boat, "path_beyond_m": float(line.intersection(beyond).length),
                    "fence_beyond_m2": float(p.region.intersection(beyond).area)})
    return out


def plan_fleet_outputs(map_path: Path, pattern: str, params: PlanParams, fleet: Fleet,
                       outputs: list[tuple[Path, str, int]], *, crs: str | None = None, polarity: str = "white",
                       start: LonLat | None = None, end: LonLat | None = None) -> dict[str, Any]:
    """Plan every boat's part and write every output at once. Returns the figures."""
    t0 = time.monotonic()
    river = load_map(map_path, crs=crs, polarity=polarity, start=start, end=end)
    fp = plan_fleet(river, pattern, params, fleet)
    plans = [boat_plan(fp, p, pattern, params, fleet) for p in fp.parts]
    blobs: list[tuple[Path, bytes]] = []
    for target, what, k in outputs:
        if what == "plan":
            blobs.append((target, dumps(plans[k - 1])))
        elif what == "preview":
            blobs.append((target, fleet_png(fp, f"{river.provenance.source}: {pattern}, s = {params.spacing_m:g} m, "
                                            f"{len(fp.parts)} boats, seam overlap {fleet.overlap_m:g} m")))
        else:
            blobs.extend(export_files(plans[k - 1], target))
    write_all(blobs)
    single_t = fp.single.time.total_s if fp.single.time is not None else 0.0
    plan_name = _plan_target(outputs)
    times = [p.time_s for p in fp.parts]
    return {
        "pattern": pattern, "map": river.provenance.to_json(), "boats": len(fp.parts),
        "seam_overlap_m": fleet.overlap_m, "rounds": fp.rounds,
        "single_predicted_time_s": round(single_t, 1),
        "time_spread_pct": round(100.0 * fp.spread, 2),
        "fleet_time_to_single": round(max(times) / max(single_t, 1e-9), 4),
        "coverage": {k: round(v, 3) for k, v in coverage_figures(fp, params.footprint).items()},
        "intrusion": intrusion_figures(fp),
        "parts": [{"boat": p.boat, "plan": str(boat_path(plan_name, p.boat)) if plan_name is not None else None,
                   "boat_speed_mps": p.speed_mps, "u0_m": round(p.u0_m, 1), "u1_m": round(p.u1_m, 1),
                   "predicted_time_s": round(p.time_s, 1), "crosslines": p.crosslines,
                   "launch_to_start_m": None if p.launch_m is None else round(p.launch_m, 1),
                   "metrics": plans[p.boat - 1].metrics} for p in fp.parts],
        "warnings": [*fp.warnings, *fp.single.warnings],
        "outputs": [str(p) for p, _ in blobs], "elapsed_s": round(time.monotonic() - t0, 3),
    }


def _plan_target(outputs: list[tuple[Path, str, int]]) -> Path | None:
    for path, what, k in outputs:
        if what == "plan" and k == 1:
            name = path.name.replace(".boat1", "", 1)
            return path.with_name(name)
    return None


def boat_plan(fp: FleetPlan, p: BoatPart, pattern: str, params: PlanParams, fleet: Fleet) -> Plan:
    """One boat's plan file: its part's water (grown by the overlap) is its geofence."""
    sub = p.river
    bp = replace(params, boat_speed_mps=p.speed_mps)
    m = metrics_mod.compute(p.path.pts, p.path.roles, sub.water_local, footprint_m=bp.footprint,
                            margin_m=bp.margin_m, start=sub.start_local, graph=p.path.frame.graph,
                            bound_m=p.path.bound_m)
    if p.path.time is not None:
        m = metrics_mod.with_times(m, p.path.time.total_s, p.path.time_bound_s, p.path.time_lower_bound_s)
    plan = to_plan(sub, pattern, bp, p.path, m, sub.end_lonlat)
    extra: dict[str, Any] = {
        "fleet": {"boat": p.boat, "boats": len(fp.parts), "u0_m": round(p.u0_m, 1), "u1_m": round(p.u1_m, 1),
                  "seam_overlap_m": fleet.overlap_m, "reach": fp.river.provenance.to_json()}}
    if p.crosslines:
        extra["crosslines"] = {"pct": fleet.crosslines_pct, "lines": p.crosslines, "at": "seams"}
    return replace(plan, parameters={**plan.parameters, **extra})


COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def fleet_png(fp: FleetPlan, title: str) -> bytes:
    """Every boat's part and path on one picture."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    water = fp.river.water_local
    x0, y0, x1, y1 = water.bounds
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    fig, ax = plt.subplots(figsize=(11, max(4.0, min(11.0, 11 * aspect + 1))), dpi=110)
    for poly in shapely.get_parts(water):
        ax.fill(*poly.exterior.xy, color="#cfe3f3", lw=0)
        for ring in poly.interiors:
            ax.fill(*ring.xy, color="white", lw=0)
    for p in fp.parts:
        c = COLOURS[(p.boat - 1) % len(COLOURS)]
        for poly in shapely.get_parts(p.region):
            ax.plot(*poly.exterior.xy, color=c, lw=0.8, ls="--", alpha=0.7)
        pts = p.pts_in(fp.river)
        t = p.time_s / 3600
        ax.plot(pts[:, 0], pts[:, 1], color=c, lw=0.6, label=f"boat {p.boat}: {p.speed_mps:g} m/s, {t:.2f} h")
        ax.plot(*pts[0], "o", color=c, ms=6)
        ax.plot(*pts[-1], "s", color=c, ms=6)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("m east")
    ax.set_ylabel("m north")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


