"""What the CLI commands do, without argparse: plan a map into files, measure a plan."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from drivers.shared.fileio import write_all
from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.plans import metrics as metrics_mod
from missions.plans.assemble import to_plan
from missions.plans.exports import export_files
from missions.plans.planfile import dumps, read_plan
from missions.plans.preview import caption_text, cluster_regions, detail_window, render_png
from missions.river.geo import LocalProjection, LonLat
from missions.river.maps import load_map


def plan_outputs(map_path: Path, pattern: str, params: PlanParams, outputs: list[tuple[Path, str]], *,
                 crs: str | None = None, polarity: str = "white", start: LonLat | None = None,
                 end: LonLat | None = None, crosslines_pct: float | None = None) -> dict[str, Any]:
    """Plan and write every output at once (all or nothing). Returns the metrics summary."""
    t0 = time.monotonic()
    river = load_map(map_path, crs=crs, polarity=polarity, start=start, end=end)
    path = plan_path(river, pattern, params)
    crossline_ids: list[int] = []
    if crosslines_pct is not None:  # check lines across the main lines (docs/survey.md, QC)
        from missions.planner.crosslines import add_crosslines

        path, crossline_ids = add_crosslines(path, crosslines_pct)
    m = metrics_mod.compute(path.pts, path.roles, river.water_local, footprint_m=params.footprint,
                            margin_m=params.margin_m, start=river.start_local, graph=path.frame.graph,
                            bound_m=path.bound_m)
    if path.time is not None:
        m = metrics_mod.with_times(m, path.time.total_s, path.time_bound_s, path.time_lower_bound_s)
    plan = to_plan(river, pattern, params, path, m, river.end_lonlat)
    if crossline_ids:
        from dataclasses import replace

        plan = replace(plan, parameters={**plan.parameters,
                                         "crosslines": {"pct": crosslines_pct, "lines": crossline_ids}})
    blobs: list[tuple[Path, bytes]] = []
    for target, what in outputs:
        if what == "plan":
            blobs.append((target, dumps(plan)))
        elif what == "preview":
            regions = (cluster_regions(river.water_local, path.frame.centreline, path.clusters,
                                       path.frame.max_water_width_m * 2)
                       if path.clusters else None)
            title = (f"{river.provenance.source}: {pattern}, s = {params.spacing_m:g} m, margin "
                     f"{params.margin_m:g} m" + (f"  ({river.provenance.attribution})" if river.provenance.attribution else ""))
            centre, size = detail_window(river.water_local, path.frame.width_m)
            blobs.append((target, render_png(river.water_local, path.pts, path.roles, start=river.start_local,
                                             title=title, caption=caption_text(pattern, params.spacing_m, plan.metrics),
                                             cluster_polys=regions, detail_centre=centre, detail_size_m=size)))
        else:
            blobs.extend(export_files(plan, target))
    write_all(blobs)
    return {"pattern": pattern, "map": river.provenance.to_json(), "metrics": m.to_json(),
            "warnings": list(path.warnings), "outputs": [str(p) for p, _ in blobs],
            "elapsed_s": round(time.monotonic() - t0, 3)}


def plan_metrics(plan_path_: Path, map_path: Path | None, crs: str | None = None,
                 footprint_m: float | None = None) -> dict[str, Any]:
    from missions.plans.plancheck import fence_polygon, outside_warnings

    plan = read_plan(plan_path_)
    fence = fence_polygon(plan.fence_inclusion, plan.fence_exclusion)
    p = plan.parameters
    footprint = footprint_m if footprint_m is not None else p.get("footprint_m", p.get("spacing_m"))
    if footprint is None:
        from missions.errors import PlanFileError

        raise PlanFileError(str(plan_path_), "riverine.parameters.footprint_m",
                            "unknown (the plan has no riverine block); give --footprint M")
    if map_path is not None:
        river = load_map(map_path, crs=crs, start=plan.start_lonlat)
        water, proj = river.water_local, river.projection
    else:
        if fence is None:
            from missions.errors import PlanFileError

            raise PlanFileError(str(plan_path_), "geoFence.polygons", "no inclusion polygon; give --map")
        proj = LocalProjection.around(fence)
        water = proj.geometry_to_local(fence)
        from missions.river.maps import check_extent

        check_extent(str(plan_path_), "geoFence.polygons", water)  # an edited fence the size of a country
    import numpy as np

    x, y = proj.to_local(np.asarray([it.lon for it in plan.items]), np.asarray([it.lat for it in plan.items]))
    pts = np.column_stack([x, y])
    sx, sy = proj.to_local(*plan.start_lonlat)
    m = metrics_mod.compute(pts, [it.role for it in plan.items], water,
                            footprint_m=float(footprint),
                            margin_m=float(p.get("margin_m", 0.0)), start=(float(sx), float(sy)),
                            bound_m=float(plan.metrics.get("bound_length_m", 0.0) or 0.0))
    m = metrics_mod.with_times(m, *_plan_times(plan, pts, water, proj, map_path))
    # Where the items lie: a plan edited by hand or a script still gives normal figures.
    checks: list[str] = []
    if fence is not None:
        checks += outside_warnings(pts, proj.geometry_to_local(fence), "the plan's geofence")
    if map_path is not None:
        checks += outside_warnings(pts, water, f"the water of {map_path.name} (ashore)")
    checks = [f"{plan_path_}: {c}" for c in checks]  # the crew may measure several plans at once
    return {"pattern": plan.pattern, "plan": str(plan_path_), "metrics": m.to_json(),
            "warnings": [*checks, *plan.warnings, *plan.metrics.get("warnings", [])]}


def _plan_times(plan: Any, pts: Any, water: Any, proj: LocalProjection,
                map_path: Path | None) -> tuple[float, float, float]:
    """The time model on the plan's own current and boat speed (parameters ``current``,
    ``boat_speed_mps``, ``wp_speed_mps``), the current laid on the measured water; the
    time bounds (the pattern's, and L-Cover's strict one) are the plan's own (they need the
    pattern's frame)."""
    from missions.errors import BadInputError
    from missions.planner.current import CurrentSpec, StillWater, build_current
    from missions.planner.timing import BoatModel, predict

    def number(x: object) -> float:  # the planner's figures, which the file may not hold
        return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else 0.0

    p = plan.parameters  # speeds and current checked by planfile (finite, in range, a string)
    boat = BoatModel(float(p.get("boat_speed_mps", 2.0) or 2.0), p.get("wp_speed_mps"))
    spec = p.get("current")
    current: Any = StillWater()
    if spec:
        from missions.planner.frame import ReachFrame

        start = proj.to_local(*plan.start_lonlat)
        end_ll = p.get("end_lonlat") or (plan.items[-1].lon, plan.items[-1].lat)
        end = proj.to_local(float(end_ll[0]), float(end_ll[1]))
        frame = ReachFrame.build(water, (float(start[0]), float(start[1])), (float(end[0]), float(end[1])),
                                 margin_m=float(p.get("margin_m", 3.0)), step_m=float(p.get("delta_w_m", 10.0)),
                                 source=str(map_path or plan.source), extend_ends=True)
        try:
            current = build_current(CurrentSpec.parse(str(spec), "riverine.parameters.current", plan.source),
                                    frame, proj, "riverine.parameters.current")
        except BadInputError:  # its grid or depth map is not here: the planner's own figure
            return (number(plan.metrics.get("predicted_time_s")), number(plan.metrics.get("time_bound_s")),
                    number(plan.metrics.get("time_lower_bound_s")))
    est = predict(pts, current, boat)
    return est.total_s, number(plan.metrics.get("time_bound_s")), number(plan.metrics.get("time_lower_bound_s"))
